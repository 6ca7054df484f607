"""The package installs like a library: its wheel holds every module, py.typed and the meshes.

The wheel is built from a copy of the source files (so the checkout gets no ``build/`` or
``*.egg-info``), listed with :mod:`zipfile` against the files of the checkout, then
installed with ``pip install --target`` into a temporary folder where a fresh interpreter,
started outside the checkout and unable to import gmsh, reads a committed mesh from it.
"""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from mpi4py import MPI

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fenicsx_mpm"

pytestmark = pytest.mark.skipif(
    MPI.COMM_WORLD.size > 1, reason="builds and installs a wheel (serial only)"
)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(PACKAGE, src / "fenicsx_mpm", ignore=shutil.ignore_patterns("__pycache__"))
    dist = tmp / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    proc = subprocess.run(
        [*cmd, "--quiet", "--wheel-dir", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (whl,) = dist.glob("fenicsx_mpm-*.whl")
    return whl


def _expected_files() -> set[str]:
    """Every module, py.typed and every committed mesh file, as paths inside the wheel."""
    files = {p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}
    files |= {PACKAGE / "py.typed"}
    mesh_dir = PACKAGE / "data" / "meshes"
    files |= set(mesh_dir.glob("*.xdmf")) | set(mesh_dir.glob("*.h5"))
    return {p.relative_to(ROOT).as_posix() for p in files}


def test_committed_meshes_are_package_data():
    from fenicsx_mpm.meshes import MESH_DIR, VANE_LAYERED, VANE_SIZES

    assert MESH_DIR.resolve().is_relative_to(PACKAGE.resolve())
    for name in sorted(VANE_SIZES | VANE_LAYERED):
        for suffix in (".xdmf", ".h5"):
            assert (MESH_DIR / f"vane_{name}{suffix}").is_file(), f"vane_{name}{suffix}"


def test_wheel_holds_every_module_py_typed_and_the_meshes(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = _expected_files()
    assert any(n.endswith(".h5") for n in expected) and "fenicsx_mpm/py.typed" in expected
    assert expected <= names, sorted(expected - names)
    # The h5 files are the committed bytes, not empty placeholders.
    with zipfile.ZipFile(wheel) as z:
        for name in sorted(n for n in expected if n.endswith(".h5")):
            assert z.getinfo(name).file_size == (ROOT / name).stat().st_size, name
    # Nothing from outside the package (tests, demos, the gmsh scripts) is in it.
    assert all(n.startswith(("fenicsx_mpm/", "fenicsx_mpm-")) for n in names), sorted(names)


def test_installed_wheel_reads_its_shipped_mesh_without_gmsh(wheel, tmp_path):
    target = tmp_path / "site"
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps"]
    proc = subprocess.run(
        [*cmd, "--target", str(target), str(wheel)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    blocker = tmp_path / "blocker"
    blocker.mkdir()
    (blocker / "gmsh.py").write_text("raise ImportError('gmsh imported: a mesh was regenerated')\n")
    script = (
        "from mpi4py import MPI\n"
        "import fenicsx_mpm, fenicsx_mpm.meshes as m\n"
        "msh, ct, ft = m.load_vane_mesh(MPI.COMM_WORLD, 'layered-small')\n"
        "print(fenicsx_mpm.__file__, m.MESH_DIR, msh.topology.index_map(3).size_global)\n"
    )
    env = {"PYTHONPATH": f"{blocker}:{target}", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    module, mesh_dir, cells = proc.stdout.split()
    assert Path(module).is_relative_to(target) and Path(mesh_dir).is_relative_to(target)
    assert int(cells) == 1488  # the committed layered-small mesh (meshes/README.md)
