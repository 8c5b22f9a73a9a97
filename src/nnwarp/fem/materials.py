"""Hyperelastic materials: energy density, first Piola-Kirchhoff stress and its derivative.

Every material is a small frozen dataclass holding the Lame parameters ``mu`` and ``lam``
(Pa, the unit of Young's modulus) with three methods vectorized over a batch of
deformation gradients ``F`` of shape (m,3,3):

- ``energy(F)`` : (m,) strain energy density psi(F) (J/m^3 = Pa),
- ``pk1(F)`` : (m,3,3) first Piola-Kirchhoff stress P = dpsi/dF (Pa),
- ``dpk1(F)`` : (m,9,9) dP/dF flattened row-major, ``dpk1[e, 3*i+j, 3*k+l] = dP_ij/dF_kl``
  (Pa). It is the Hessian of psi, hence symmetric.

Derivations (psi, then P; the derivative dP[dF] is linear in the increment dF).

Linear (small strain), e = (F + F^T)/2 - I::

    psi = mu e:e + lam/2 tr(e)^2,   P = 2 mu e + lam tr(e) I,
    dP  = mu (dF + dF^T) + lam tr(dF) I.

Co-rotational, in the form of McAdams et al., "Efficient elasticity for character
skinning with contact and collisions", SIGGRAPH 2011, with the polar decomposition
F = R S::

    psi = mu ||F - R||^2 + lam/2 tr(R^T F - I)^2,   P = 2 mu (F - R) + lam tr(S - I) R.

R comes from the rotation-variant SVD F = U diag(sigma) V^T (Irving, Teran, Fedkiw,
"Invertible finite elements for robust simulation of large deformation", SCA 2004): if
det U < 0 or det V < 0 the last column and sigma_3 change sign, so U, V and R = U V^T are
proper rotations and S = V diag(sigma) V^T for every F, inverted ones included. Since
tr(R^T dR S) = 0, dP = 2 mu dF + lam (R:dF) R + (lam tr(S - I) - 2 mu) dR. Writing
dR = R [w]_x, the symmetric part of R^T dF = [w]_x S + dS gives
(tr(S) I - S) w = axial(R^T dF - dF^T R) (McAdams et al. 2011, Sec. 4). In the basis V the
matrix tr(S) I - S is diagonal with entries sigma_j + sigma_k; when an entry nears zero
(an element about to invert through a flat state, where R jumps) it is clamped from below
at ``1e-6 max(sigma_1, 1)``, so dP/dF stays finite (large, never NaN).

St. Venant-Kirchhoff, E = (F^T F - I)/2::

    psi = mu E:E + lam/2 tr(E)^2,   P = F (2 mu E + lam tr(E) I) = F S2,
    dP  = dF S2 + F (2 mu dE + lam tr(dE) I),   dE = (dF^T F + F^T dF)/2.

Neo-Hookean, the form used by the NNWarp paper, I1 = tr(F^T F), J = det F::

    psi = mu/2 (I1 - 3) + h(J),   h(J) = -mu log J + lam/2 (log J)^2,
    P   = mu F + h'(J) cof(F),
    dP  = mu dF + h''(J) (cof(F):dF) cof(F) + h'(J) dcof(F)[dF],

with cof(F) = J F^-T, written as the polynomial cof_ij = 1/2 eps_imn eps_jpq F_mp F_nq
(so defined for J <= 0) and dcof_ij[dF] = eps_imn eps_jpq F_nq dF_mp; dJ = cof(F):dF.

Inversion safety of the Neo-Hookean model. log J is undefined for J <= 0 and h blows up as
J -> 0+, so a Newton iterate that inverts an element would give NaN. For J < J_min (the
field ``j_min``) the volumetric term h is replaced by its second-order Taylor expansion
about J_min::

    h(J) = h(Jm) + h'(Jm) (J - Jm) + h''(Jm)/2 (J - Jm)^2,   J < Jm,

which matches h, h' and h'' at Jm: the energy is C2, P and dP/dF are continuous, and all
three are finite (polynomial) for J <= 0. Where h''(Jm) = (mu + lam - lam log Jm)/Jm^2 > 0
(every lam >= 0, and a negative one down to -mu / (1 - log Jm): Poisson's ratio above
-0.217 at Jm = 0.1; below it the material is refused), the extension is a convex parabola
that keeps pushing an inverted element back towards positive volume. This is the
energy-extrapolation idea of Irving, Teran, Fedkiw (SCA 2004) and of Stomakhin, Howes,
Schroeder, Teran, "Energetically consistent invertible elasticity", SCA 2012, applied to
the volume term only (the isochoric term mu/2 (I1 - 3) is a polynomial and needs no
care).

Default J_min = 0.1. It changes nothing for J >= 0.1, i.e. for any element keeping more
than a tenth of its rest volume. The bending and twisting deformations NNWarp simulates
(nu 0.3-0.49) keep J close to 1, and reaching J = 0.1 costs a volume energy
h(0.1) ~ 2.3 mu + 2.65 lam, far above what the forces in those scenes supply, so only
transient Newton iterates ever see the extension. A much smaller J_min would buy nothing
physical and make the extension stiffer: its curvature h''(Jm) grows like 1/Jm^2 (about
100 (mu + 3.3 lam) at 0.1 but 10^4 (mu + 5.6 lam) at 0.01, against mu + lam at rest),
which worsens the conditioning of the Newton systems exactly when an element inverts.

Stable Neo-Hookean (Smith, de Goes, Kim, "Stable Neo-Hookean flesh simulation", ACM TOG
37(2), 2018, Eqs. 13-14 and Sec. 3.4) is provided too: with mu' = 4/3 mu,
lam' = lam + 5/6 mu (so it matches linear elasticity with the Lame mu, lam at rest) and
alpha = 1 + 3 mu' / (4 lam')::

    psi = mu'/2 (I1 - 3) + lam'/2 (J - alpha)^2 - mu'/2 log(I1 + 1) - psi_0,

with psi_0 = lam'/2 (1 - alpha)^2 - mu'/2 log 4 so that psi(I) = 0 (a constant; it changes
no force). It is defined and smooth for every F, inverted or flat, without extrapolation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nnwarp.errors import ParameterError

__all__ = [
    "MATERIAL_NAMES",
    "MAX_BODY_FORCE",
    "MAX_DENSITY",
    "MAX_FORCE",
    "MAX_GRAVITY",
    "MAX_TRACTION",
    "MAX_YOUNG",
    "MIN_YOUNG",
    "Corotational",
    "LinearElastic",
    "Material",
    "NeoHookean",
    "StVK",
    "StableNeoHookean",
    "canonical_material",
    "check_body_force",
    "check_density",
    "check_force",
    "check_gravity",
    "check_traction",
    "finite_number",
    "lame_parameters",
    "material_by_name",
    "material_class",
]

FloatArray = NDArray[np.float64]

# Levi-Civita symbol eps_ijk.
_EPS3 = np.zeros((3, 3, 3))
_EPS3[0, 1, 2] = _EPS3[1, 2, 0] = _EPS3[2, 0, 1] = 1.0
_EPS3[0, 2, 1] = _EPS3[2, 1, 0] = _EPS3[1, 0, 2] = -1.0

# dcof_ij/dF_kl = eps_ikn eps_jlq F_nq, as a (81, 9) matrix acting on vec(F).
_DCOF = np.einsum("ikn,jlq->ijklnq", _EPS3, _EPS3).reshape(81, 9)

_I3 = np.eye(3)
_I9 = np.eye(9)
# vec(I) vec(I)^T and the symmetrizer (dF + dF^T)/2 as 9x9 matrices.
_II = np.outer(_I3.ravel(), _I3.ravel())
_SYM = 0.5 * (np.einsum("ik,jl->ijkl", _I3, _I3) + np.einsum("il,jk->ijkl", _I3, _I3)).reshape(9, 9)

# Relative floor of the co-rotational denominators sigma_j + sigma_k.
_ROT_DENOM_FLOOR = 1e-6

MAX_YOUNG = 1e30
"""The largest Young's modulus taken (Pa): no material is stiffer than ~1e12 Pa, so this
leaves room for any unit system, while near 1e300 the stiffness matrix overflows float64
(its Cholesky factorization then failed on a NaN pivot, naming no parameter)."""

MIN_YOUNG = 1e-30
"""The smallest Young's modulus taken (Pa): the softest gels are ~1 Pa, so this leaves
room for any unit system, while near 1e-300 the displacements (f / E) overflow float64
(a static solve of E = 1e-300 gave a displacement of 1e302, "converged")."""

# The loads' bounds, likewise far above any physical case: near 1e300 the nodal forces
# (density |g| V, a field's magnitude V, a traction's or pressure's t A, or a point force)
# overflow float64, and the solves gave inf or NaN displacements (still "converged") or
# "force on node 0 is not finite". With both below 1e30, gravity's body force density |g|
# stays below 1e60 (`MAX_BODY_FORCE`, a field's bound), far from float64's 1.8e308.
MAX_DENSITY = 1e30
"""The largest mass density taken (kg/m^3): nothing is denser than ~5e17 kg/m^3 (a
neutron star; osmium 2.3e4), so this leaves room for any unit system."""

MAX_GRAVITY = 1e30
"""The largest gravity taken, |g| (m/s^2): none is stronger than ~1e12 m/s^2 (at a
neutron star's surface; the Earth's 9.81)."""

MAX_FORCE = 1e30
"""The largest point force taken, |f| (N): the Sun pulls the whole Earth with ~4e22 N."""

MAX_BODY_FORCE = MAX_DENSITY * MAX_GRAVITY
"""The largest body force per unit volume taken, the size of a directional or circular
field's ``magnitude`` (N/m^3; the loads multiply it by the nodal volumes, as gravity's
density g): 1e60, the most a gravity load may carry (`MAX_DENSITY` times `MAX_GRAVITY`),
so a field can stand for any gravity taken. The densest matter under the strongest
gravity gives ~5e29 N/m^3 (water on the Earth ~1e4)."""

MAX_TRACTION = MAX_YOUNG
"""The largest traction |t| or pressure |p| taken (Pa): a stress, bounded as Young's
modulus is (`MAX_YOUNG`), so it strains even the stiffest material taken by at most
~100%. No solid withstands more than ~1e11 Pa (graphene's ideal strength; the pressure
at the Earth's centre is 3.6e11 Pa)."""


def check_density(rho: float, name: str = "density") -> None:
    """Refuse a density that is not a finite number > 0 (a string or bool included) or
    is above `MAX_DENSITY`, naming ``name`` (a scene key or option)."""
    if isinstance(rho, bool | np.bool_) or not isinstance(
        rho, int | float | np.integer | np.floating
    ):
        raise ParameterError(f"{name} must be a number, got {rho!r}")
    if not (math.isfinite(rho) and rho > 0):
        raise ParameterError(f"{name} must be a finite number > 0, got {float(rho)}")
    _at_most(rho, MAX_DENSITY, name, "kg/m^3", "nothing is denser than ~5e17 kg/m^3")


def check_gravity(g: ArrayLike, name: str = "gravity g") -> None:
    """Refuse a gravity vector longer than `MAX_GRAVITY`, naming ``name``."""
    _at_most(g, MAX_GRAVITY, name, "m/s^2", "no gravity is stronger than ~1e12 m/s^2")


def check_force(f: ArrayLike, name: str = "point force") -> None:
    """Refuse a point force longer than `MAX_FORCE`, naming ``name``."""
    _at_most(f, MAX_FORCE, name, "N", "the Sun pulls the Earth with ~4e22 N")


def check_body_force(magnitude: float, name: str = "body force magnitude") -> None:
    """Refuse a body force field's magnitude (either sign) above `MAX_BODY_FORCE`,
    naming ``name``."""
    why = "the densest matter under the strongest gravity gives ~5e29 N/m^3"
    _at_most(magnitude, MAX_BODY_FORCE, name, "N/m^3", why)


def check_traction(t: ArrayLike, name: str = "traction") -> None:
    """Refuse a traction vector longer than `MAX_TRACTION`, or a pressure (a number,
    either sign) above it, naming ``name``."""
    _at_most(t, MAX_TRACTION, name, "Pa", "no solid withstands more than ~1e11 Pa")


def _at_most(value: ArrayLike, limit: float, name: str, unit: str, why: str) -> None:
    """`check_density`'s, `check_gravity`'s, `check_force`'s, `check_body_force`'s and
    `check_traction`'s check: a number by its size, a vector by its length; the message
    names ``name`` and the bound."""
    v = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} must be finite, got {v.tolist()}")
    size = math.hypot(*v.ravel())  # no overflow on the way: (1e300, 1e300) has length 1.4e300
    if size > limit:
        raise ParameterError(
            f"{name} must be at most {limit:g} {unit}{' in length' if v.ndim else ''} ({why};"
            f" near 1e300 the forces overflow float64), got {size:g}"
        )


def finite_number(value: object, name: str) -> float:
    """``value`` as a float, refused with a message naming ``name`` where it is not a real
    number (a string or bool included: float() took "5e3" and True) or not finite."""
    if isinstance(value, bool | np.bool_ | str | bytes):
        raise ParameterError(f"{name} must be a real number, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be finite, got {x}")
    return x


def lame_parameters(E: float, nu: float) -> tuple[float, float]:
    """Lame parameters of an isotropic material from Young's modulus and Poisson's ratio.

    Parameters
    ----------
    E : Young's modulus (Pa), `MIN_YOUNG` <= E <= `MAX_YOUNG`.
    nu : Poisson's ratio, -1 < nu < 0.5.

    Returns
    -------
    mu : shear modulus E / (2 (1 + nu)) (Pa).
    lam : first Lame parameter E nu / ((1 + nu) (1 - 2 nu)) (Pa).

    Raises
    ------
    ParameterError
        If E or nu is non-finite or out of range (E outside [`MIN_YOUNG`, `MAX_YOUNG`]); the message
        names the parameter.
    """
    E = finite_number(E, "E (Young's modulus)")
    nu = finite_number(nu, "nu (Poisson's ratio)")
    if E <= 0.0:
        raise ParameterError(f"E (Young's modulus) must be > 0, got {E}")
    if E < MIN_YOUNG:
        raise ParameterError(
            f"E (Young's modulus) must be at least {MIN_YOUNG:g} Pa (the softest gels are ~1 Pa;"
            f" near 1e-300 the displacements overflow float64), got {E:g}"
        )
    if E > MAX_YOUNG:
        raise ParameterError(
            f"E (Young's modulus) must be at most {MAX_YOUNG:g} Pa (no material is stiffer"
            f" than ~1e12 Pa; near 1e300 the stiffness overflows float64), got {E:g}"
        )
    if not -1.0 < nu < 0.5:
        raise ParameterError(f"nu (Poisson's ratio) must lie in (-1, 0.5), got {nu}")
    mu = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return mu, lam


def _as_batch(F: ArrayLike) -> FloatArray:
    A = np.asarray(F, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (3, 3):
        raise ParameterError(f"F must be a batch of 3x3 matrices, shape (m,3,3); got {A.shape}")
    return A


def _cofactor(F: FloatArray) -> FloatArray:
    """Cofactor matrices cof(F) = det(F) F^-T, (m,3,3); rows are cross products of rows."""
    f0, f1, f2 = F[:, 0, :], F[:, 1, :], F[:, 2, :]
    return np.stack([np.cross(f1, f2), np.cross(f2, f0), np.cross(f0, f1)], axis=1)


def _dcofactor(F: FloatArray) -> FloatArray:
    """Derivative of cof(F), (m,9,9) with [e, 3i+j, 3k+l] = dcof_ij/dF_kl (linear in F)."""
    return (F.reshape(-1, 9) @ _DCOF.T).reshape(-1, 9, 9)


def _outer9(A: FloatArray, B: FloatArray) -> FloatArray:
    """vec(A) vec(B)^T for batches of 3x3 matrices, (m,9,9)."""
    a = A.reshape(-1, 9)
    b = B.reshape(-1, 9)
    return a[:, :, None] * b[:, None, :]


def _rotation_variant_svd(F: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """F = U diag(sigma) V^T with U, V proper rotations (sigma_3 may be negative).

    Returns
    -------
    U : (m,3,3), sigma : (m,3) with sigma_1 >= sigma_2 >= |sigma_3|, V : (m,3,3).
    """
    U, sigma, Vt = np.linalg.svd(F)
    V = np.swapaxes(Vt, 1, 2).copy()
    U = U.copy()
    sigma = sigma.copy()
    for M in (U, V):
        flip = np.linalg.det(M) < 0.0
        M[flip, :, 2] *= -1.0
        sigma[flip, 2] *= -1.0
    return U, sigma, V


class Material(Protocol):
    """What every material offers; see the module docstring for the conventions."""

    name: ClassVar[str]
    mu: float
    lam: float

    def energy(self, F: ArrayLike) -> FloatArray:
        """Energy density, (m,), of deformation gradients F, (m,3,3)."""
        ...

    def pk1(self, F: ArrayLike) -> FloatArray:
        """First Piola-Kirchhoff stress dpsi/dF, (m,3,3)."""
        ...

    def dpk1(self, F: ArrayLike) -> FloatArray:
        """dP/dF flattened row-major, (m,9,9)."""
        ...

    def energy_and_pk1(self, F: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(energy (m,), pk1 (m,3,3)) together, sharing what both need."""
        ...


@dataclass(frozen=True)
class _LameMaterial:
    """Shared fields and validation: Lame parameters mu (> 0) and lam (Pa)."""

    mu: float
    lam: float

    def __post_init__(self) -> None:
        mu = finite_number(self.mu, "mu (shear modulus)")
        lam = finite_number(self.lam, "lam (first Lame parameter)")
        if mu <= 0.0:
            raise ParameterError(f"mu (shear modulus) must be > 0, got {mu}")
        if lam + 2.0 * mu / 3.0 <= 0.0:
            raise ParameterError(f"bulk modulus lam + 2 mu / 3 must be > 0, got lam={lam}, mu={mu}")
        E = mu * (3.0 * lam + 2.0 * mu) / (lam + mu)  # `lame_parameters`' E (inf if huge)
        if not E <= MAX_YOUNG * (1.0 + 1e-12):  # (E, nu) -> (mu, lam) -> E rounds off
            raise ParameterError(
                f"the Young's modulus of mu={mu:g}, lam={lam:g}, mu (3 lam + 2 mu) / (lam + mu),"
                f" must be at most {MAX_YOUNG:g} Pa (no material is stiffer than ~1e12 Pa;"
                f" near 1e300 the stiffness overflows float64), got {E:g}"
            )
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "lam", lam)

    @classmethod
    def from_young_poisson(cls, E: float, nu: float) -> Self:
        """Build the material from Young's modulus E (Pa) and Poisson's ratio nu.

        Raises
        ------
        ParameterError
            If E <= 0, nu outside (-1, 0.5), or either is non-finite.
        """
        mu, lam = lame_parameters(E, nu)
        return cls(mu, lam)

    def energy_and_pk1(self, F: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(energy (m,), pk1 (m,3,3)); a material may share work between the two."""
        return self.energy(F), self.pk1(F)


@dataclass(frozen=True)
class LinearElastic(_LameMaterial):
    """Small-strain linear elasticity, psi = mu e:e + lam/2 tr(e)^2, e = sym(F) - I.

    Parameters
    ----------
    mu, lam : Lame parameters (Pa).
    """

    name: ClassVar[str] = "linear"

    def _strain(self, F: FloatArray) -> FloatArray:
        return 0.5 * (F + np.swapaxes(F, 1, 2)) - _I3

    def energy(self, F: ArrayLike) -> FloatArray:
        """Energy density (Pa) of F, (m,3,3) -> (m,)."""
        e = self._strain(_as_batch(F))
        tr = np.trace(e, axis1=1, axis2=2)
        return self.mu * np.einsum("eij,eij->e", e, e) + 0.5 * self.lam * tr**2

    def pk1(self, F: ArrayLike) -> FloatArray:
        """Stress P = 2 mu e + lam tr(e) I (Pa), (m,3,3) -> (m,3,3)."""
        e = self._strain(_as_batch(F))
        tr = np.trace(e, axis1=1, axis2=2)
        return 2.0 * self.mu * e + self.lam * tr[:, None, None] * _I3

    def dpk1(self, F: ArrayLike) -> FloatArray:
        """dP/dF (Pa), (m,3,3) -> (m,9,9); constant in F."""
        F = _as_batch(F)
        C = 2.0 * self.mu * _SYM + self.lam * _II
        return np.repeat(C[None], F.shape[0], axis=0)


@dataclass(frozen=True)
class Corotational(_LameMaterial):
    """Co-rotational elasticity (McAdams et al. 2011), inversion-safe polar decomposition.

    psi = mu ||F - R||_F^2 + lam/2 tr(R^T F - I)^2 with F = R S, R a proper rotation.

    Parameters
    ----------
    mu, lam : Lame parameters (Pa).
    """

    name: ClassVar[str] = "corotational"

    def energy(self, F: ArrayLike) -> FloatArray:
        """Energy density (Pa) of F, (m,3,3) -> (m,)."""
        _, sigma, _ = _rotation_variant_svd(_as_batch(F))
        tr = sigma.sum(axis=1) - 3.0
        return self.mu * ((sigma - 1.0) ** 2).sum(axis=1) + 0.5 * self.lam * tr**2

    def pk1(self, F: ArrayLike) -> FloatArray:
        """Stress P = 2 mu (F - R) + lam tr(S - I) R (Pa), (m,3,3) -> (m,3,3)."""
        F = _as_batch(F)
        U, sigma, V = _rotation_variant_svd(F)
        R = U @ np.swapaxes(V, 1, 2)
        tr = sigma.sum(axis=1) - 3.0
        return 2.0 * self.mu * (F - R) + self.lam * tr[:, None, None] * R

    def dpk1(self, F: ArrayLike) -> FloatArray:
        """dP/dF (Pa), (m,3,3) -> (m,9,9); see the module docstring for dR."""
        F = _as_batch(F)
        U, sigma, V = _rotation_variant_svd(F)
        R = U @ np.swapaxes(V, 1, 2)
        tr = sigma.sum(axis=1) - 3.0
        # (tr(S) I - S)^-1 = V diag(1/d) V^T, d_j = sum(sigma) - sigma_j, clamped.
        d = sigma.sum(axis=1, keepdims=True) - sigma
        floor = _ROT_DENOM_FLOOR * np.maximum(sigma[:, :1], 1.0)
        d = np.maximum(d, floor)
        Minv = np.einsum("eaj,ej,ebj->eab", V, 1.0 / d, V)
        # w = Minv L vec(dF) with L_c,kl = -eps_cal R_ka, and vec(dR) = L^T w.
        L = -np.einsum("cal,eka->eckl", _EPS3, R).reshape(-1, 3, 9)
        dR = np.swapaxes(L, 1, 2) @ Minv @ L
        coef = self.lam * tr - 2.0 * self.mu
        return 2.0 * self.mu * _I9 + self.lam * _outer9(R, R) + coef[:, None, None] * dR


@dataclass(frozen=True)
class StVK(_LameMaterial):
    """St. Venant-Kirchhoff, psi = mu E:E + lam/2 tr(E)^2 with E = (F^T F - I)/2.

    Parameters
    ----------
    mu, lam : Lame parameters (Pa).
    """

    name: ClassVar[str] = "stvk"

    def _green(self, F: FloatArray) -> FloatArray:
        return 0.5 * (np.swapaxes(F, 1, 2) @ F - _I3)

    def _pk2(self, E: FloatArray) -> FloatArray:
        tr = np.trace(E, axis1=1, axis2=2)
        return 2.0 * self.mu * E + self.lam * tr[:, None, None] * _I3

    def energy(self, F: ArrayLike) -> FloatArray:
        """Energy density (Pa) of F, (m,3,3) -> (m,)."""
        E = self._green(_as_batch(F))
        tr = np.trace(E, axis1=1, axis2=2)
        return self.mu * np.einsum("eij,eij->e", E, E) + 0.5 * self.lam * tr**2

    def pk1(self, F: ArrayLike) -> FloatArray:
        """Stress P = F (2 mu E + lam tr(E) I) (Pa), (m,3,3) -> (m,3,3)."""
        F = _as_batch(F)
        return F @ self._pk2(self._green(F))

    def dpk1(self, F: ArrayLike) -> FloatArray:
        """dP/dF (Pa), (m,3,3) -> (m,9,9).

        dP_ij/dF_kl = delta_ik S_lj + mu (F_il F_kj + (F F^T)_ik delta_jl) + lam F_ij F_kl,
        S the second Piola-Kirchhoff stress.
        """
        F = _as_batch(F)
        S = self._pk2(self._green(F))
        FFt = F @ np.swapaxes(F, 1, 2)
        H = np.einsum("ik,elj->eijkl", _I3, S)
        H += self.mu * np.einsum("eil,ekj->eijkl", F, F)
        H += self.mu * np.einsum("eik,jl->eijkl", FFt, _I3)
        H = H.reshape(-1, 9, 9)
        H += self.lam * _outer9(F, F)
        return H


@dataclass(frozen=True)
class NeoHookean(_LameMaterial):
    """Compressible Neo-Hookean, psi = mu/2 (I1 - 3) - mu log J + lam/2 (log J)^2.

    The volume term is continued below ``j_min`` by its second-order Taylor expansion
    (C2 energy extrapolation), so energy, stress and dP/dF are finite for J <= 0; see the
    module docstring for the choice of the default.

    Parameters
    ----------
    mu, lam : Lame parameters (Pa).
    j_min : volume ratio below which the volume term is extrapolated, 0 < j_min < 1.
    """

    j_min: float = 0.1
    name: ClassVar[str] = "neo-hookean"

    def __post_init__(self) -> None:
        super().__post_init__()
        j_min = finite_number(self.j_min, "j_min")
        if not 0.0 < j_min < 1.0:
            raise ParameterError(f"j_min must lie in (0, 1), got {j_min}")
        object.__setattr__(self, "j_min", j_min)
        # The extension below j_min is convex only where h''(j_min) > 0: a negative lam
        # (nu < 0) below -mu / (1 - log j_min) made the energy unbounded below under
        # compression (nu = -0.3: -1152 mu at J = -10, a stress pulling into inversion).
        if self.mu + self.lam * (1.0 - math.log(j_min)) <= 0.0:
            limit = -self.mu / (1.0 - math.log(j_min))  # the smallest lam, as a ratio:
            nu_min = limit / (2.0 * (limit + self.mu))
            nu = self.lam / (2.0 * (self.lam + self.mu))
            raise ParameterError(
                f"Neo-Hookean at Poisson's ratio {nu:.3g} (lam = {self.lam:.4g}, mu ="
                f" {self.mu:.4g}) has no energy bounded below under compression: its"
                f" volume term's continuation below j_min = {j_min:g} bends down; use a"
                f" Poisson's ratio above {nu_min:.3g} (or a larger j_min)"
            )

    def _volume_terms(self, J: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """h(J), h'(J), h''(J), each (m,), with the Taylor continuation below j_min."""
        mu, lam, jm = self.mu, self.lam, self.j_min
        safe = np.maximum(J, jm)
        logJ = np.log(safe)
        h = -mu * logJ + 0.5 * lam * logJ**2
        dh = (lam * logJ - mu) / safe
        d2h = (mu + lam - lam * logJ) / safe**2
        # Below jm, safe == jm: h, dh, d2h hold the expansion's coefficients at jm.
        t = np.minimum(J - jm, 0.0)
        return h + dh * t + 0.5 * d2h * t**2, dh + d2h * t, d2h

    def energy(self, F: ArrayLike) -> FloatArray:
        """Energy density (Pa) of F, (m,3,3) -> (m,)."""
        F = _as_batch(F)
        J = np.linalg.det(F)
        h, _, _ = self._volume_terms(J)
        return 0.5 * self.mu * (np.einsum("eij,eij->e", F, F) - 3.0) + h

    def pk1(self, F: ArrayLike) -> FloatArray:
        """Stress P = mu F + h'(J) cof(F) (Pa), (m,3,3) -> (m,3,3)."""
        F = _as_batch(F)
        C = _cofactor(F)
        J = np.einsum("ej,ej->e", F[:, 0, :], C[:, 0, :])
        _, dh, _ = self._volume_terms(J)
        return self.mu * F + dh[:, None, None] * C

    def energy_and_pk1(self, F: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(energy (m,), pk1 (m,3,3)) from one cofactor and one J (J = F_0 . cof_0)."""
        F = _as_batch(F)
        C = _cofactor(F)
        J = np.einsum("ej,ej->e", F[:, 0, :], C[:, 0, :])
        h, dh, _ = self._volume_terms(J)
        psi = 0.5 * self.mu * (np.einsum("eij,eij->e", F, F) - 3.0) + h
        return psi, self.mu * F + dh[:, None, None] * C

    def dpk1(self, F: ArrayLike) -> FloatArray:
        """dP/dF (Pa), (m,3,3) -> (m,9,9)."""
        F = _as_batch(F)
        C = _cofactor(F)
        J = np.einsum("ej,ej->e", F[:, 0, :], C[:, 0, :])
        _, dh, d2h = self._volume_terms(J)
        return (
            self.mu * _I9 + d2h[:, None, None] * _outer9(C, C) + dh[:, None, None] * _dcofactor(F)
        )


@dataclass(frozen=True)
class StableNeoHookean(_LameMaterial):
    """Stable Neo-Hookean of Smith, de Goes, Kim (2018), smooth for inverted F.

    The fields are the ordinary Lame parameters; the energy uses the paper's
    reparameterization mu' = 4/3 mu, lam' = lam + 5/6 mu, so that at rest it agrees with
    linear elasticity with (mu, lam).

    Parameters
    ----------
    mu, lam : Lame parameters (Pa).
    """

    name: ClassVar[str] = "stable-neo-hookean"

    def _params(self) -> tuple[float, float, float]:
        mu_s = 4.0 * self.mu / 3.0
        lam_s = self.lam + 5.0 * self.mu / 6.0
        return mu_s, lam_s, 1.0 + 0.75 * mu_s / lam_s

    def energy(self, F: ArrayLike) -> FloatArray:
        """Energy density (Pa) of F, (m,3,3) -> (m,)."""
        F = _as_batch(F)
        mu_s, lam_s, alpha = self._params()
        I1 = np.einsum("eij,eij->e", F, F)
        J = np.linalg.det(F)
        rest = 0.5 * lam_s * (1.0 - alpha) ** 2 - 0.5 * mu_s * math.log(4.0)
        return (
            0.5 * mu_s * (I1 - 3.0)
            + 0.5 * lam_s * (J - alpha) ** 2
            - 0.5 * mu_s * np.log(I1 + 1.0)
            - rest
        )

    def pk1(self, F: ArrayLike) -> FloatArray:
        """Stress mu' (1 - 1/(I1 + 1)) F + lam' (J - alpha) cof(F) (Pa), (m,3,3)."""
        F = _as_batch(F)
        mu_s, lam_s, alpha = self._params()
        I1 = np.einsum("eij,eij->e", F, F)
        C = _cofactor(F)
        J = np.einsum("ej,ej->e", F[:, 0, :], C[:, 0, :])
        a = mu_s * (1.0 - 1.0 / (I1 + 1.0))
        return a[:, None, None] * F + (lam_s * (J - alpha))[:, None, None] * C

    def dpk1(self, F: ArrayLike) -> FloatArray:
        """dP/dF (Pa), (m,3,3) -> (m,9,9)."""
        F = _as_batch(F)
        mu_s, lam_s, alpha = self._params()
        I1 = np.einsum("eij,eij->e", F, F)
        C = _cofactor(F)
        J = np.einsum("ej,ej->e", F[:, 0, :], C[:, 0, :])
        a = mu_s * (1.0 - 1.0 / (I1 + 1.0))
        b = 2.0 * mu_s / (I1 + 1.0) ** 2
        return (
            a[:, None, None] * _I9
            + b[:, None, None] * _outer9(F, F)
            + lam_s * _outer9(C, C)
            + (lam_s * (J - alpha))[:, None, None] * _dcofactor(F)
        )


_REGISTRY: dict[str, type[_LameMaterial]] = {
    "linear": LinearElastic,
    "corotational": Corotational,
    "corot": Corotational,
    "stvk": StVK,
    "neo-hookean": NeoHookean,
    "neohookean": NeoHookean,
    "stable-neo-hookean": StableNeoHookean,
    "stable-neohookean": StableNeoHookean,
}

MATERIAL_NAMES: tuple[str, ...] = tuple(_REGISTRY)
"""Every name (aliases included) that `material_by_name` accepts."""


def material_class(name: str) -> type[_LameMaterial] | None:
    """The material class a name means (`MATERIAL_NAMES`, case-insensitive), or None:
    aliases such as "corot" and "corotational" give the same class."""
    return _REGISTRY.get(str(name).strip().lower())


def canonical_material(name: str) -> str:
    """The one name of a material (`MATERIAL_NAMES`' first for its class: "corot" ->
    "corotational", "NeoHookean" -> "neo-hookean"), which nets, references and the
    family's net are keyed by; an unknown name is given back as it is (its reader names
    it). An alias compared as given refused a matching net and dropped the family net."""
    cls = material_class(name)
    if cls is None:
        return name
    return next(k for k, c in _REGISTRY.items() if c is cls)


def material_by_name(name: str, E: float, nu: float) -> Material:
    """Build a material from its name, Young's modulus and Poisson's ratio.

    Parameters
    ----------
    name : one of "linear", "corotational" (or "corot"), "stvk", "neo-hookean" (or
        "neohookean"), "stable-neo-hookean" (or "stable-neohookean"); case-insensitive.
    E : Young's modulus (Pa), E > 0.
    nu : Poisson's ratio in (-1, 0.5).

    Returns
    -------
    The material instance.

    Raises
    ------
    ParameterError
        For an unknown name (the message lists the valid ones) or bad E, nu.
    """
    cls = material_class(name)
    if cls is None:
        valid = ", ".join(repr(n) for n in MATERIAL_NAMES)
        raise ParameterError(f"unknown material {name!r}; valid names: {valid}")
    return cls.from_young_poisson(E, nu)  # type: ignore[return-value]
