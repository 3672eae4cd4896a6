"""Grübler-Kutzbach mobility (RBOT101 §4.4) on mechanisms whose mobility is known."""
from __future__ import annotations

import pytest

from rbot_kinematics.errors import KinematicsError
from rbot_kinematics.mobility import grubler


def test_grubler_kutzbach_known_mechanisms():
    assert grubler(4, "RRRR", space="planar") == 1  # four-bar linkage (eq. 4.4.6)
    assert grubler(4, "RRRR") == -2  # ... which the spatial eq. 4.4.4 gets wrong, as RBOT101 says
    assert grubler(4, "RSSR") == 2  # RSSR: 1 + the idle spin of the SS coupler (RBOT101 Fig. 4.8)
    assert grubler(14, "UPS" * 6) == 6  # Stewart-Gough: base + platform + 2 links per leg, 18 joints
    assert grubler(5, "RRPR") == 4  # SCARA: open chain of 4 joints
    assert grubler(7, [1] * 6) == 6  # a 6R arm like the UR5e
    assert grubler(4, [1, 1, 1, 1], space="spherical") == 1  # spherical four-bar


def test_grubler_rejects_bad_input():
    with pytest.raises(KinematicsError, match="space"):
        grubler(4, "RRRR", space="hyperbolic")
    with pytest.raises(KinematicsError, match="joint 'Q'"):
        grubler(4, "RRRQ")
    with pytest.raises(KinematicsError, match="n_links"):
        grubler(0, "R")
