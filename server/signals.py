"""The one vocabulary of signal names (SPEC §8.2, §8.3), from controller to CSV.

These names are a stable interface: other tools read them.  Append, never rename.
"""

JOINTS = ("u1", "u2", "l1", "l2")

# SPEC §8.2, in this order; more columns may follow them.
STATE_COLUMNS: tuple[str, ...] = (
    "t",
    "x_b",
    "dx_b",
    "defl_meas",
    *(f"q_{j}" for j in JOINTS),
    *(f"dq_{j}" for j in JOINTS),
    *(f"dq_cmd_{j}" for j in JOINTS),
    "ee_u_x",
    "ee_u_y",
    "ee_l_x",
    "ee_l_y",
    "cmd_u_x",
    "cmd_u_y",
    "cmd_l_x",
    "cmd_l_y",
    "det_j_u",
    "det_j_l",
    "sigma_u",
    "sigma_l",
    "latch_u",
    "latch_l",
    "mismatch_u",
    "mismatch_l",
    "deadman",
    "estop",
)

# Our additions after the stable block:
#  stall_*      1 while the arm is commanded but adj(J) u_r = 0 (SC stalled at a singularity)
#  limit_scale  the single factor (0..1) the limit shaper applied to all four joints
#  limit_flags  bit mask of the limits that acted this tick (LIMIT_* in control/limits.py)
#  vs_u, vs_l   1 while that arm suppresses vibration
#  rns_singular 1 while a reactionless or suppressing arm is at its algorithmic
#               singularity (H_bm ≈ 0: it cannot produce x-momentum)
#  xb_est, dxb_est  the controller's base-state observer (from the strain gauge)
#  homing       1 while a reset drives the arms home (control/homing.py)
EXTRA_COLUMNS: tuple[str, ...] = (
    "stall_u",
    "stall_l",
    "limit_scale",
    "limit_flags",
    "vs_u",
    "vs_l",
    "rns_singular",
    "xb_est",
    "dxb_est",
    "homing",
)

LOG_COLUMNS: tuple[str, ...] = STATE_COLUMNS + EXTRA_COLUMNS

# A 3-link upper arm (model `redundant`, SPEC §2.6) logs these after the columns above;
# a 2-link model has none of them.
#  det_je_u  det J_e of the extended Jacobian [J; H_bm] (kg m³); det_j_u is then
#            |j1 × j2| = √det(J Jᵀ), zero at a kinematic singularity
#  sing_u    the singularity near: 0 none, 1 kinematic, 2 algorithmic (SPEC §4.5)
REDUNDANT_COLUMNS: tuple[str, ...] = ("q_u3", "dq_u3", "dq_cmd_u3", "det_je_u", "sing_u")

# The row the compiled tick fills, the loop shares and a recording stores, whatever
# the model: a 2-link model leaves the redundant columns at 0, and every output (CSV,
# MCAP, telemetry) gives only `log_columns(links)`.
ROW_COLUMNS: tuple[str, ...] = LOG_COLUMNS + REDUNDANT_COLUMNS

# Joint slots of the compiled tick, u3 empty (0) on a 2-link upper arm.
JOINT_SLOTS = ("u1", "u2", "u3", "l1", "l2")


def log_columns(links_u: int) -> tuple[str, ...]:
    """The state-log columns of a model whose upper arm has `links_u` links."""
    return ROW_COLUMNS if links_u == 3 else LOG_COLUMNS


def joints(links_u: int) -> tuple[str, ...]:
    """The joints of a model, in its order (u1 u2 [u3] l1 l2)."""
    return JOINT_SLOTS if links_u == 3 else JOINTS


# Columns that hold whole numbers (flags, signs): written as integers in CSV.
INT_COLUMNS = frozenset(
    {
        "sigma_u",
        "sigma_l",
        "latch_u",
        "latch_l",
        "mismatch_u",
        "mismatch_l",
        "deadman",
        "estop",
        "stall_u",
        "stall_l",
        "limit_flags",
        "vs_u",
        "vs_l",
        "rns_singular",
        "homing",
        "sing_u",
    }
)

N_AXES = 4
N_BUTTONS = 17
# SPEC §8.3: operator-input CSV.
INPUT_COLUMNS: tuple[str, ...] = (
    "t",
    *(f"ax{i}" for i in range(N_AXES)),
    *(f"b{i}" for i in range(N_BUTTONS)),
)
