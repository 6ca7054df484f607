"""UFL forms of one implicit MPM load step on the mesh of P2 parents.

All integrals are cell integrals over the parent mesh *in its initial
geometry* with the exact per-child rule (one point at each child centroid).
The grid configuration at the start of the step is a P1-iso-P2 displacement
``Ug`` of the initial mesh (zero for a reset grid, the accumulated motion for
a grid that follows the body, a rigid rotation for the vane's mesh), so the
DOLFINx geometry never changes and a particle's reference coordinates stay
meaningful whatever the mesh motion.

Particle sums enter as quadrature-element coefficients, one value per child:

* ``S``  = Σ_p V₀_p τ_p / |child|₀     (Kirchhoff stress times initial volume),
* ``A``  = Σ_p V₀_p ∂τ_p/∂ΔF̄ / |child|₀ (consistent tangent of the return map),
* ``w``  = Σ_p v_p / |child|₀          (particle volume at the start of the step),

where |child|₀ is the child's volume in the initial mesh. With spatial
gradients G = ∇ₓ₀(·) Fg⁻¹ ΔF⁻¹ the internal virtual work is
Σ_p V₀_p τ_p : ∇ₓ δv = ∫ S : ∇δv Fg⁻¹ ΔF⁻¹ dx₀, exact per child because the
basis gradients are constant on a child.

F̄-patch: ΔF̄ = (ΔJ̄/ΔJ)^{1/3} ΔF on every child of a patch (= parent), with
ΔJ̄ = Σ_e W_e ΔJ_e / Σ_e W_e over the children of the patch weighted by the
particle volume W_e they hold (empty children carry no weight: only active
children take part, and nearly empty ones count as little as they hold).
The tangent is K_loc + C D⁻¹ B, with ΔJ̄ a DG0 coefficient on the parents:
``K_loc`` differentiates at fixed ΔJ̄, ``C = ∂R/∂ΔJ̄``, ``B`` the linearised
weighted sum Σ W ΔJ tr(ΔF⁻¹ dΔF) and ``D = Σ W`` the patch weight.
"""

from dataclasses import dataclass

import numpy as np

import basix.ufl
import dolfinx
import dolfinx.fem
import ufl

from fenicsx_mpm.subdivision import child_quadrature

__all__ = ["ACTIVE", "StepForms", "create_step_forms", "iso_element"]

ACTIVE = 1
"""Subdomain id of the active parent cells (those holding particles) in every form."""


def iso_element() -> basix.ufl._ElementBase:
    """The vector P1-iso-P2 element: 10 nodes per parent, linear on each of its 8 children."""
    return basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1, shape=(3,))


@dataclass
class StepForms:
    """Spaces, coefficient functions and compiled forms of the load step.

    Attributes:
        V: Vector P1-iso-P2 space of the displacement increment.
        du: Displacement increment Δu of the step (the Newton iterate).
        Ug: Grid displacement from the initial mesh at the start of the step.
        S: Per-child stress density (quadrature function, 3×3).
        A: Per-child tangent density (quadrature function, 3×3×3×3).
        w: Per-child particle-volume density (quadrature function, scalar).
        Jbar: Patch volume ratio ΔJ̄ per parent (DG0); unused for the F formulation.
        Q0: DG0 space of the patches.
        fbar: Whether the F̄-patch formulation is used.
        small_strain: Whether linearised kinematics are used.
        compiled: Compiled forms by name: ``residual``, ``tangent`` and, for F̄,
            ``coupling`` (C), ``patch_gradient`` (B), ``patch_weight`` (D).
        dF_expr: Compiled expression of ΔF at the 8 child points.
    """

    V: dolfinx.fem.FunctionSpace
    du: dolfinx.fem.Function
    Ug: dolfinx.fem.Function
    S: dolfinx.fem.Function
    A: dolfinx.fem.Function
    w: dolfinx.fem.Function
    Jbar: dolfinx.fem.Function
    Q0: dolfinx.fem.FunctionSpace
    fbar: bool
    small_strain: bool
    compiled: dict
    dF_expr: dolfinx.fem.Expression

    def create(self, name: str, active_cells: np.ndarray) -> dolfinx.fem.Form:
        """A DOLFINx form of the compiled form ``name`` integrated over ``active_cells`` only."""
        compiled, spaces = self.compiled[name]
        coefficients = {f: f for f in (self.du, self.Ug, self.S, self.A, self.w, self.Jbar)}
        cells = np.asarray(active_cells, dtype=np.int32)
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
    form_compiler_options: dict | None = None,
    jit_options: dict | None = None,
) -> StepForms:
    """Build and compile, once, every form and expression of the load step.

    Args:
        msh: Mesh of P2 parents (affine tetrahedra).
        fbar: Use the F̄-patch formulation (else the unmodified F).
        small_strain: Linearised kinematics (for comparisons with plain FE).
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
    V = dolfinx.fem.functionspace(msh, iso_element())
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
    S, A, w = dolfinx.fem.Function(QT), dolfinx.fem.Function(QA), dolfinx.fem.Function(QS)
    Jbar = dolfinx.fem.Function(Q0, name="Jbar")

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
    identity = ufl.Identity(3)
    if small_strain:
        dF = identity + ufl.grad(du)
        grad_v, d_dF = ufl.grad(v), ufl.grad(dv)
        residual = ufl.inner(S, grad_v) * dx
        tangent = ufl.inner(_contract(A, d_dF), grad_v) * dx
        forms = {"residual": (residual, [V]), "tangent": (tangent, [V, V])}
    else:
        Fg_inv = ufl.inv(identity + ufl.grad(Ug))
        dF = identity + ufl.grad(du) * Fg_inv
        dF_inv = ufl.inv(dF)
        grad_v = ufl.grad(v) * Fg_inv * dF_inv  # spatial gradient at the end of the step
        d_dF = ufl.grad(dv) * Fg_inv  # directional derivative of ΔF
        geometric = -ufl.inner(S, grad_v * d_dF * dF_inv)  # from d(ΔF⁻¹)
        residual = ufl.inner(S, grad_v) * dx
        if fbar:
            dJ = ufl.det(dF)
            ratio = (Jbar / dJ) ** (1.0 / 3.0)
            tr_rate = ufl.tr(dF_inv * d_dF)
            d_dFbar_local = ratio * (d_dF - tr_rate / 3.0 * dF)
            tangent = (ufl.inner(_contract(A, d_dFbar_local), grad_v) + geometric) * dx
            theta, theta_t = ufl.TestFunction(Q0), ufl.TrialFunction(Q0)
            coupling = ufl.inner(_contract(A, ratio / 3.0 * theta_t / Jbar * dF), grad_v) * dx
            patch_gradient = w * dJ * tr_rate * theta * dx
            patch_weight = w * theta * dx
            forms = {
                "residual": (residual, [V]),
                "tangent": (tangent, [V, V]),
                "coupling": (coupling, [V, Q0]),
                "patch_gradient": (patch_gradient, [Q0, V]),
                "patch_weight": (patch_weight, [Q0]),
            }
        else:
            tangent = (ufl.inner(_contract(A, d_dF), grad_v) + geometric) * dx
            forms = {"residual": (residual, [V]), "tangent": (tangent, [V, V])}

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
    dF_expr = dolfinx.fem.Expression(
        dF, pts, comm=comm, form_compiler_options=form_compiler_options, jit_options=jit_options
    )
    return StepForms(V, du, Ug, S, A, w, Jbar, Q0, fbar, small_strain, compiled, dF_expr)


def _contract(A, H):
    """The double contraction A : H of a 4th-order tensor with a 2nd-order one, (A:H)_ij."""
    i, j, k, l = ufl.indices(4)
    return ufl.as_tensor(A[i, j, k, l] * H[k, l], (i, j))
