"""UFL forms of one implicit MPM load step on the mesh of P2 parents.

All integrals are cell integrals over the parent mesh *in its initial
geometry* with the exact per-child rule (one point at each child centroid).
The grid configuration at the start of the step is a P1-iso-P2 displacement
``Ug`` of the initial mesh (zero for a reset grid, the accumulated motion for
a grid that follows the body, a rigid rotation for the vane's mesh), so the
DOLFINx geometry never changes and a particle's reference coordinates stay
meaningful whatever the mesh motion.

The basis gradients are constant on a child, so everything the forms need is one
value per child, computed with numpy in :mod:`fenicsx_mpm.step_assembly` from the
particle sums and the child's kinematics and passed as quadrature-element
coefficients. With G = ∇₀v and H = ∇₀δu the gradients on the initial mesh, the forms
are those of an anisotropic linear problem:

* residual ``∫ P : G dx₀`` with P = S Mᵀ, S = Σ_p V₀_p τ_p / |child|₀ and
  M = Fg⁻¹ ΔF⁻¹ (so P : G = S : ∇ₓδv, the internal virtual work at the end of the step);
* tangent ``∫ G : Â : H dx₀``, Â the derivative of P with respect to H (the return
  map's tangent Σ V₀ ∂τ/∂ΔF̄ chained with ΔF̄(ΔF) at fixed ΔJ̄, and the geometric term);
* for F̄ (ΔF̄ = (ΔJ̄/ΔJ)^{1/3} ΔF, ΔJ̄ = Σ_e W_e ΔJ_e / Σ_e W_e over the children of
  the patch weighted by the particle volume W_e they hold): ``C = ∫ c : G θ_t``
  (= ∂R/∂ΔJ̄), ``B = ∫ β : H θ`` (the linearised weighted sum Σ W ΔJ tr(ΔF⁻¹ dΔF)) and
  ``D = ∫ w θ`` (the patch weight, w = W/|child|₀) on the DG0 space θ of the parents;
  the tangent is K + C D⁻¹ B, assembled in one pass by the numba kernel of
  :mod:`fenicsx_mpm.tangent_kernel` (the UFL forms of K, C, B and D are its reference).

Only the kinematics ΔF (and Fg, once per step) are compiled expressions of Δu and Ug.
Compared with forms that do the kinematics per quadrature point, these kernels cost
no more than a plain elasticity kernel of the same space, and they compile once for
every formulation.
"""

from dataclasses import dataclass

import numpy as np

import basix.ufl
import dolfinx
import dolfinx.fem
import ufl

from fenicsx_mpm.subdivision import child_quadrature
from fenicsx_mpm.tangent_kernel import tangent_form

__all__ = [
    "ACTIVE",
    "StepForms",
    "check_displacement_space",
    "create_step_forms",
    "displacement_space",
    "iso_element",
]

ACTIVE = 1
"""Subdomain id of the active parent cells (those holding particles) in every form."""


def iso_element() -> basix.ufl._ElementBase:
    """The vector P1-iso-P2 element: 10 nodes per parent, linear on each of its 8 children."""
    return basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1, shape=(3,))


def displacement_space(msh: dolfinx.mesh.Mesh) -> dolfinx.fem.FunctionSpace:
    """The displacement space of a mesh of P2 parents: vector P1-iso-P2.

    Build it first, as in DOLFINx, to make boundary conditions before the problem and pass
    it as ``MPMProblem(..., V=V, bcs=...)``.
    """
    return dolfinx.fem.functionspace(msh, iso_element())


def check_displacement_space(V: dolfinx.fem.FunctionSpace, msh: dolfinx.mesh.Mesh) -> None:
    """Refuse a space that is not the vector P1-iso-P2 space of ``msh``.

    Raises:
        ValueError: Naming what differs.
    """
    if V.mesh is not msh:
        raise ValueError("V must be a space on the problem's mesh (displacement_space(msh))")
    if V.ufl_element() != iso_element():
        raise ValueError(
            f"V must be the vector P1-iso-P2 space (displacement_space(msh)), got {V.ufl_element()}"
        )


@dataclass
class StepForms:
    """Spaces, coefficient functions and compiled forms of the load step.

    Attributes:
        V: Vector P1-iso-P2 space of the displacement increment.
        du: Displacement increment Δu of the step (the Newton iterate).
        Ug: Grid displacement from the initial mesh at the start of the step.
        P: Per-child force density S Mᵀ (quadrature function, 3×3).
        A: Per-child tangent density Â (quadrature function, 3×3×3×3).
        c: Per-child F̄ coupling density (quadrature function, 3×3).
        beta: Per-child F̄ patch-gradient density (quadrature function, 3×3).
        w: Per-child particle-volume density (quadrature function, scalar).
        Q0: DG0 space of the patches.
        fbar: Whether the F̄-patch formulation is used.
        small_strain: Whether linearised kinematics are used.
        compiled: Compiled forms by name: ``residual``, ``tangent`` and, for F̄,
            ``coupling`` (C), ``patch_gradient`` (B), ``patch_weight`` (D).
        dF_expr: Compiled expression of ΔF at the 8 child points.
        Fg_expr: Compiled expression of the grid's deformation gradient Fg = I + ∇₀Ug.
    """

    V: dolfinx.fem.FunctionSpace
    du: dolfinx.fem.Function
    Ug: dolfinx.fem.Function
    P: dolfinx.fem.Function
    A: dolfinx.fem.Function
    c: dolfinx.fem.Function
    beta: dolfinx.fem.Function
    w: dolfinx.fem.Function
    Q0: dolfinx.fem.FunctionSpace
    fbar: bool
    small_strain: bool
    compiled: dict
    dF_expr: dolfinx.fem.Expression
    Fg_expr: dolfinx.fem.Expression

    def create(
        self, name: str, active_cells: np.ndarray, *, ffcx: bool = False
    ) -> dolfinx.fem.Form:
        """A DOLFINx form of the compiled form ``name`` integrated over ``active_cells`` only.

        The tangent is the child-by-child numba kernel of :mod:`fenicsx_mpm.tangent_kernel`,
        for F̄ with the condensed patch term: K + C D⁻¹ B in one form. ``ffcx=True`` gives
        FFCx's form of K alone (C, B and D are the forms ``coupling``, ``patch_gradient``
        and ``patch_weight``).
        """
        cells = np.asarray(active_cells, dtype=np.int32)
        if name == "tangent" and not ffcx:
            fbar = (self.c, self.beta, self.w) if self.fbar else None
            return tangent_form(self.V, self.A, cells, fbar)
        compiled, spaces = self.compiled[name]
        coefficients = {f: f for f in (self.P, self.A, self.c, self.beta, self.w)}
        return dolfinx.fem.create_form(
            compiled,
            spaces,
            self.V.mesh,
            {dolfinx.fem.IntegralType.cell: [(ACTIVE, cells)]},
            coefficients,
            {},
        )


def create_step_forms(
    msh: dolfinx.mesh.Mesh,
    *,
    fbar: bool,
    small_strain: bool = False,
    V: dolfinx.fem.FunctionSpace | None = None,
    form_compiler_options: dict | None = None,
    jit_options: dict | None = None,
) -> StepForms:
    """Build and compile, once, every form and expression of the load step.

    Args:
        msh: Mesh of P2 parents (affine tetrahedra).
        fbar: Use the F̄-patch formulation (else the unmodified F).
        small_strain: Linearised kinematics (for comparisons with plain FE).
        V: The displacement space (:func:`displacement_space`), built here if not given.
        form_compiler_options: Passed to FFCx.
        jit_options: Passed to the JIT compiler.

    Returns:
        The step's spaces, coefficients and compiled forms.

    Raises:
        ValueError: For F̄ with linearised kinematics (F̄ is a finite-strain device here).
    """
    if fbar and small_strain:
        raise ValueError("the F̄-patch formulation needs finite-strain kinematics")
    pts, wts = child_quadrature()
    if V is None:
        V = displacement_space(msh)
    check_displacement_space(V, msh)
    quad = {"points": pts, "weights": wts}
    QT = dolfinx.fem.functionspace(
        msh, basix.ufl.quadrature_element("tetrahedron", value_shape=(3, 3), **quad)
    )
    QA = dolfinx.fem.functionspace(
        msh, basix.ufl.quadrature_element("tetrahedron", value_shape=(3, 3, 3, 3), **quad)
    )
    QS = dolfinx.fem.functionspace(msh, basix.ufl.quadrature_element("tetrahedron", **quad))
    Q0 = dolfinx.fem.functionspace(msh, ("DG", 0))
    du, Ug = dolfinx.fem.Function(V, name="du"), dolfinx.fem.Function(V, name="Ug")
    P, A, w = dolfinx.fem.Function(QT), dolfinx.fem.Function(QA), dolfinx.fem.Function(QS)
    c, beta = dolfinx.fem.Function(QT), dolfinx.fem.Function(QT)

    dx = ufl.Measure(
        "dx",
        domain=msh,
        subdomain_id=ACTIVE,
        metadata={
            "quadrature_rule": "custom",
            "quadrature_points": pts,
            "quadrature_weights": wts,
        },
    )
    v, dv = ufl.TestFunction(V), ufl.TrialFunction(V)
    G, H = ufl.grad(v), ufl.grad(dv)
    forms = {
        "residual": (ufl.inner(P, G) * dx, [V]),
        "tangent": (ufl.inner(_contract(A, H), G) * dx, [V, V]),
    }
    if fbar:
        theta, theta_t = ufl.TestFunction(Q0), ufl.TrialFunction(Q0)
        forms["coupling"] = (ufl.inner(c, G) * theta_t * dx, [V, Q0])
        forms["patch_gradient"] = (ufl.inner(beta, H) * theta * dx, [Q0, V])
        forms["patch_weight"] = (w * theta * dx, [Q0])

    comm = msh.comm
    compiled = {
        name: (
            dolfinx.fem.compile_form(
                comm, form, form_compiler_options=form_compiler_options, jit_options=jit_options
            ),
            spaces,
        )
        for name, (form, spaces) in forms.items()
    }
    identity = ufl.Identity(3)
    Fg = identity + ufl.grad(Ug)
    dF = identity + (ufl.grad(du) if small_strain else ufl.grad(du) * ufl.inv(Fg))

    def expression(e):
        return dolfinx.fem.Expression(
            e, pts, comm=comm, form_compiler_options=form_compiler_options, jit_options=jit_options
        )

    return StepForms(
        V, du, Ug, P, A, c, beta, w, Q0, fbar, small_strain, compiled,
        expression(dF), expression(Fg),
    )  # fmt: skip


def _contract(A, H):
    """The double contraction A : H of a 4th-order tensor with a 2nd-order one, (A:H)_ij."""
    i, j, k, l = ufl.indices(4)
    return ufl.as_tensor(A[i, j, k, l] * H[k, l], (i, j))
