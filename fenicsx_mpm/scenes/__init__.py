"""The scenes of the demos: set-ups with a known answer, shared by demos, studies and tests.

* :mod:`~fenicsx_mpm.scenes.stretch`: uniaxial stretch of the five-tet cube (paper Figs. 3-4);
* :mod:`~fenicsx_mpm.scenes.column`: elastic column under its own weight;
* :mod:`~fenicsx_mpm.scenes.fe_comparison`: one small-strain step against plain DOLFINx FE;
* :mod:`~fenicsx_mpm.scenes.vane`: the vane shear test (paper Fig. 5), to small and large
  rotations;
* :mod:`~fenicsx_mpm.scenes.tbar`: a rough cylinder dragged through undrained clay in plane
  strain (the T-bar, Randolph & Houlsby's N = 11.94).
"""
