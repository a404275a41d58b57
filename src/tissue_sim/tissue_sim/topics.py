"""Topic, service and frame names of the wire contract (no rclpy, so offline tools share them)."""

FRAME_ID = "tissue"

OBSERVATION_TOPIC = "/tissue/observation"
MESH_TRUE_TOPIC = "/tissue/mesh_true"
MESH_ESTIMATE_TOPIC = "/tissue/mesh_estimate"
PULL_COMMAND_TOPIC = "/tissue/pull_command"
PULL_EXECUTED_TOPIC = "/tissue/pull_executed"
TARGET_TOPIC = "/tissue/target"
MARKERS_TOPIC = "/tissue/markers"
RESET_SERVICE = "/tissue/reset"
