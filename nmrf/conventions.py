"""Facts that several commands share, each stated once.

Collision kinds, their state sizes and default horizons; the time step of the reach engine;
the ROS topic names and the metadata record that ``nmrf simulate`` writes and ``nmrf ingest``
reads. Anything that must agree between writer and reader lives here and nowhere else.
"""

from __future__ import annotations

KINDS = ("unconstrained", "constrained")

#: length of the state of each collision model: [x_r, v_r, x_h, v_h] and [x_r, v_r]
STATE_DIM = {"unconstrained": 4, "constrained": 2}

#: contact classes of the collision models (models/collision.py): the paper's Kelvin–Voigt
#: (spring ‖ damper) and the standard linear solid (Zener: spring ‖ (spring + damper in series))
CONTACTS = ("kelvin", "zener")
#: the class that ``nmrf identify`` and ``nmrf.identify`` fit unless told otherwise: the Zener, measured to
#: verify faster at as good coverage (cli/identify.py, docs/results.md); the estimator keeps the paper's
CONTACT_DEFAULT = "zener"
#: how ``nmrf identify`` and ``nmrf.identify`` calibrate unless told otherwise (pipeline/stages/identify.py,
#: CALIBRATIONS, DEFAULT_SCALE): cross-fit, with its score scale per kind chosen on development draws with
#: the Zener class (CONTACT_DEFAULT). On the benchmark's draws 0-5 it kept >= 95 % of unseen collisions
#: inside in 5 of 6 draws per kind at narrower sets than split's (unconstrained 71.4 N against 80.0 N,
#: split 3 of 6 draws; constrained 89.5 N against 98.2 N, split 5 of 6); docs/identification.md,
#: "Coverage per training draw". split is one option away
CALIBRATION_DEFAULT = "cross-fit"

#: default case length / reachability horizon after the contact onset [s] (paper Sec. V-A)
HORIZON_DEFAULT_S = {"unconstrained": 0.06, "constrained": 0.5}

#: time step of the reach engine and of the identification grid [s]
STEP_S = 1e-3

#: default ROS 2 topics of a collision experiment and of a trajectory recording
TOPIC_WRENCH = "/ft_sensor/wrench"
TOPIC_HAND = "/vicon/hand/hand"
TOPIC_ROBOT = "/vicon/impactor/impactor"
TOPIC_DESIRED = "/impedance_controller/desired_pose"
TOPIC_JOINTS = "/joint_states"

#: how ``nmrf simulate`` records a session: one log, one log paused between trials, one bag per trial
RECORDING_STYLES = ("continuous", "paused", "per-trial")
#: header-stamp clocks ``nmrf simulate`` can write, against the recorder's (``pipeline.simulation.sessions.CLOCKS``)
STAMP_CLOCKS = ("synced", "boot", "skewed")
#: how much contact-free time ``nmrf simulate`` leaves around trials (``pipeline.simulation.sessions.PACES``)
SESSION_PACES = ("lab", "brisk")
#: rosbag2 storage plugins of the bags ``nmrf simulate`` writes
BAG_STORAGES = ("mcap", "sqlite3")

#: name of the MCAP metadata record with the experiment's robot impedance and kind
EXPERIMENT_METADATA = "nmrf.experiment"

# Defaults that a settings object and its CLI option share (the CLI shows them in --help).
#: sample rate of ingest's uniform case grid [Hz]
RATE_HZ_DEFAULT = 1000.0
#: identification: cross-validation folds and the scenario bound's confidence parameter beta
FOLDS_DEFAULT = 5
SCENARIO_BETA_DEFAULT = 1e-3
#: online verification: control cycle [s], largest hand speed [m/s] (ISO 13855: 2.0), bounds on
#: the robot's position [m] and velocity [m/s] tracking errors
CYCLE_S_DEFAULT = 0.01
V_HAND_MAX_MPS_DEFAULT = 2.0
TRACKING_ERROR_DEFAULT = (0.01, 0.05)
#: acceleration limit [rad/s², m/s² prismatic] of URDF joints that give none (URDF has no such field)
QDD_MAX_DEFAULT = 2.0


def state_dim(kind: str) -> int:
    return STATE_DIM[kind]


#: gravity in the world frame (z up) [m/s²]; the simulators and ingest's tool-weight fit share it
GRAVITY_MPS2 = (0.0, 0.0, -9.81)
#: radius of the spherical impactor on the sample tool [m] (the simulators place contacts on it,
#: the figures label it)
IMPACTOR_RADIUS_M = 0.020
