"""Sphinx configuration of the fenicsx_mpm documentation (``make docs``)."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(ROOT))  # document the checkout, installed or not

# mpi4py before dolfinx (fenicsx_mpm's __init__ does it too): with the PyPI DOLFINx wheel
# the other order fails to load libmpi.
from mpi4py import MPI  # noqa: E402, F401

import fenicsx_mpm  # noqa: E402

project = "fenicsx_mpm"
author = "the fenicsx_mpm developers"
copyright = "the fenicsx_mpm developers"
release = fenicsx_mpm.__version__
version = release

extensions = [
    "myst_nb",  # MyST markdown and notebooks (includes myst-parser)
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax inside the site: it renders without a network
    "demo_pages",
    "api_check",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints"]
root_doc = "index"

# The demos are shown, never run: their figures are the committed demos/*.png.
nb_execution_mode = "off"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "show-inheritance": True, "exclude-members": "__init__"}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_mock_imports = ["pyvista", "gmsh", "matplotlib", "tqdm"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False

html_theme = "furo"
html_title = f"fenicsx_mpm {release}"
html_static_path: list[str] = []
