"""The one place where JSBSim's units and frames meet StateFly's.

JSBSim works in feet, pounds-force, slugs and inches, with body axes x forward, y right,
z down (FRD), a local frame x north, y east, z down (NED) and a structural frame x aft,
y right, z up. StateFly works in SI units with ``world`` z up and ``body`` x forward,
y left, z up (FLU), see docs/design.md "Frames and units". Nothing outside ``sitl/`` sees
JSBSim units; inside ``sitl/`` only this module converts.

``world`` is tied to NED by x = north, y = west, z = up, so that the world is NED turned
by 180° about x, exactly as FLU is FRD turned by 180° about x. One map therefore serves
both pairs: (x, y, z) -> (x, -y, -z), which is its own inverse.

The factors are module constants as well as functions: the 1 kHz loop multiplies by the
constants directly, because a Python call costs more than the multiplication.
"""

from __future__ import annotations

from scene.truth import Vec3

# Exact by definition (international yard and pound agreement, 1959).
M_PER_FT = 0.3048
M_PER_IN = 0.0254
KG_PER_LB = 0.45359237
G0_M_S2 = 9.80665  # standard gravity (CGPM 1901), defines the pound-force
N_PER_LBF = KG_PER_LB * G0_M_S2
KG_PER_SLUG = N_PER_LBF / M_PER_FT        # 1 slug = 1 lbf·s²/ft
KGM2_PER_SLUGFT2 = KG_PER_SLUG * M_PER_FT * M_PER_FT

FT_PER_M = 1.0 / M_PER_FT
LBF_PER_N = 1.0 / N_PER_LBF
SLUG_PER_KG = 1.0 / KG_PER_SLUG

# JSBSim turns a weight in lbs into a mass with its own constant slugtolb = 32.174049
# (FGJSBBase.h), not g0/ft = 32.17404856. Writing point-mass weights with the same
# constant makes JSBSim's mass exactly the one we asked for.
JSBSIM_LBS_PER_SLUG = 32.174049


def m_to_ft(x: float) -> float:
    return x * FT_PER_M


def ft_to_m(x: float) -> float:
    return x * M_PER_FT


def m_to_in(x: float) -> float:
    return x / M_PER_IN


def in_to_m(x: float) -> float:
    return x * M_PER_IN


def m2_to_ft2(a: float) -> float:
    return a * FT_PER_M * FT_PER_M


def n_to_lbf(f: float) -> float:
    return f * LBF_PER_N


def lbf_to_n(f: float) -> float:
    return f * N_PER_LBF


def kg_to_slug(m: float) -> float:
    """Mass, and also any coefficient in N·s/m = kg/s, which becomes lbf·s/ft = slug/s."""
    return m * SLUG_PER_KG


def slug_to_kg(m: float) -> float:
    return m * KG_PER_SLUG


def kg_to_jsbsim_lbs(m: float) -> float:
    """Mass (kg) -> the weight (lbs) that JSBSim's mass model turns back into it."""
    return m * SLUG_PER_KG * JSBSIM_LBS_PER_SLUG


def kgm2_to_slugft2(i: float) -> float:
    return i / KGM2_PER_SLUGFT2


def slugft2_to_kgm2(i: float) -> float:
    return i * KGM2_PER_SLUGFT2


def n_per_m_to_lbf_per_ft(k: float) -> float:
    """Spring rate N/m -> lbf/ft; also damping N·s/m -> lbf·s/ft (same factor)."""
    return k * LBF_PER_N * M_PER_FT


def ned_to_world(v: Vec3) -> Vec3:
    """Vector in NED (JSBSim local) -> ``world`` (x north, y west, z up); its own inverse."""
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Vec3) -> Vec3:
    """Vector in JSBSim body axes (FRD) -> ``body`` (FLU); its own inverse."""
    return (v[0], -v[1], -v[2])


def flu_to_structural_in(v: Vec3) -> Vec3:
    """Point in ``body`` (FLU, m, from the CG) -> JSBSim structural frame (x aft, y right,
    z up, inches). Valid because the model puts the CG at the structural origin."""
    return (-v[0] / M_PER_IN, -v[1] / M_PER_IN, v[2] / M_PER_IN)


def euler_ned_to_world(roll: float, pitch: float, yaw: float) -> Vec3:
    """JSBSim's ZYX Euler angles of FRD in NED (phi, theta nose-up, psi clockwise from
    north) -> ZYX angles of FLU in ``world`` (REP-103: pitch nose-down, yaw
    counter-clockwise from x). Conjugating Rz(psi)·Ry(theta)·Rx(phi) by the 180° turn
    about x negates the y and z angles and keeps x."""
    return (roll, -pitch, -yaw)


def euler_world_to_ned(roll: float, pitch: float, yaw: float) -> Vec3:
    return (roll, -pitch, -yaw)
