"""The tutorial's strip footing (demos/tutorial_footing.py) against Prandtl's bearing capacity.

Reference: a rigid strip footing on weightless Tresca clay (von Mises with c_u = ρ_y/√2 in
plane strain) bears q_u = (2 + π) c_u, smooth or rough. A displacement-based solution on a
coarse mesh is too stiff and lies above it: the refinement study on the tutorial's page
measured q/c_u = 5.496 at h = 0.2 b (the size run here), 5.454 at 0.1 b and 5.436 at 0.05 b.
The test accepts 5.14 to 5.14 × 1.10: above Prandtl, and within the coarse mesh's 6.9 %
plus a margin for round-off of a different machine or rank count.
"""

import json

import numpy as np
import pytest
from demo_runs import run_demo

PRANDTL = 2.0 + np.pi


@pytest.mark.serial
def test_tutorial_footing_reaches_prandtl(tmp_path):
    run_demo("tutorial_footing.py", tmp_path, "--h", "0.2", timeout=600)
    s = json.loads((tmp_path / "summary.json").read_text())
    q = np.array(s["q_over_cu"])
    assert s["prandtl"] == pytest.approx(PRANDTL, rel=1e-15)
    assert np.all(np.diff(q) > 0)  # the load rises with the settlement
    assert q[-1] == s["bearing_factor"]
    assert PRANDTL < q[-1] < 1.10 * PRANDTL, q[-1]
    assert q[-1] - q[-2] < 0.01 * q[-1]  # the curve has levelled off
    assert (tmp_path / "load_settlement.png").stat().st_size > 0
