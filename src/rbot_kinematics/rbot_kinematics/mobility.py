"""Mobility of mechanisms: the Grübler-Kutzbach criterion (RBOT101 §4.4.3).

``M = λ (n - g - 1) + Σ f_i`` with ``λ = 6`` in general space (RBOT101 eq. 4.4.4) and ``λ = 3`` for planar and
spherical mechanisms (RBOT101 eq. 4.4.6); ``n`` counts the links *including the fixed base*, ``g`` the joints and
``f_i`` the freedoms of joint ``i``.  The criterion counts idle freedoms too (the spin of an SS link), and can
be wrong for over-constrained mechanisms (Bennett linkage); it is a count, not a proof of mobility.
"""
from __future__ import annotations

from collections.abc import Iterable

from .errors import KinematicsError

__all__ = ["grubler", "JOINT_FREEDOMS"]

# Freedoms of the lower pairs and common joints (RBOT101 Fig. 4.7).
JOINT_FREEDOMS = {
    "R": 1,  # revolute
    "P": 1,  # prismatic
    "H": 1,  # helical (screw)
    "C": 2,  # cylindrical
    "U": 2,  # universal (Hooke)
    "E": 3,  # planar pair
    "S": 3,  # spherical
}

_LAMBDA = {"spatial": 6, "planar": 3, "spherical": 3}


def grubler(n_links: int, joints: Iterable[int | str], space: str = "spatial") -> int:
    """Grübler-Kutzbach mobility (RBOT101 eqs. 4.4.4 and 4.4.6).

    n_links: number of links including the ground/base (> 0).
    joints:  the freedom of each joint, as an int or a letter of :data:`JOINT_FREEDOMS` ("R", "S", ...);
             a string such as "RSSR" is read letter by letter.
    space:   "spatial" (λ = 6), or "planar" / "spherical" (λ = 3).
    Examples: four-bar ``grubler(4, "RRRR", "planar") == 1``; RSSR ``grubler(4, "RSSR") == 2``;
    Stewart-Gough ``grubler(14, "UPS" * 6) == 6``; SCARA ``grubler(5, "RRPR") == 4``.
    """
    if space not in _LAMBDA:
        raise KinematicsError(f"space: expected one of {sorted(_LAMBDA)}, got {space!r}")
    if isinstance(n_links, bool) or not isinstance(n_links, int) or n_links < 1:
        raise KinematicsError(f"n_links: expected a positive integer (links including the base), got {n_links!r}")
    freedoms = []
    for j in joints:
        if isinstance(j, str):
            if j.upper() not in JOINT_FREEDOMS:
                raise KinematicsError(f"joint {j!r}: expected one of {sorted(JOINT_FREEDOMS)} or an integer")
            freedoms.append(JOINT_FREEDOMS[j.upper()])
        elif isinstance(j, int) and not isinstance(j, bool) and 1 <= j <= _LAMBDA[space]:
            freedoms.append(j)
        else:
            raise KinematicsError(f"joint freedom {j!r}: expected an integer 1..{_LAMBDA[space]} or a joint letter")
    lam = _LAMBDA[space]
    return lam * (n_links - len(freedoms) - 1) + sum(freedoms)
