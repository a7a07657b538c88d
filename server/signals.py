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
    "stall_u", "stall_l", "limit_scale", "limit_flags",
    "vs_u", "vs_l", "rns_singular", "xb_est", "dxb_est", "homing",
)  # fmt: skip

LOG_COLUMNS: tuple[str, ...] = STATE_COLUMNS + EXTRA_COLUMNS

# Columns that hold whole numbers (flags, signs): written as integers in CSV.
INT_COLUMNS = frozenset({
    "sigma_u", "sigma_l", "latch_u", "latch_l", "mismatch_u", "mismatch_l", "deadman", "estop",
    "stall_u", "stall_l", "limit_flags", "vs_u", "vs_l", "rns_singular", "homing",
})  # fmt: skip

N_AXES = 4
N_BUTTONS = 17
# SPEC §8.3: operator-input CSV.
INPUT_COLUMNS: tuple[str, ...] = (
    "t",
    *(f"ax{i}" for i in range(N_AXES)),
    *(f"b{i}" for i in range(N_BUTTONS)),
)
