"""The log contract as data: topics, ROS 2 message definitions, metadata and attachment names.

Every MCAP file the workbench writes uses these declarations, and every reader takes them.
Message definitions are ROS 2 ``.msg`` text; a schema is the main definition followed by its
dependencies in the ros2msg bundle format that rosbag2, Foxglove and rerun understand.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- ROS 2 message definitions (interface text as shipped with ROS 2 Humble, comments dropped) ---

MSGDEFS: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "builtin_interfaces/msg/Duration": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/msg/TwistStamped": "std_msgs/Header header\nTwist twist\n",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/msg/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n"
    ),
    "sensor_msgs/msg/Range": (
        "uint8 ULTRASOUND=0\n"
        "uint8 INFRARED=1\n"
        "std_msgs/Header header\n"
        "uint8 radiation_type\n"
        "float32 field_of_view\n"
        "float32 min_range\n"
        "float32 max_range\n"
        "float32 range\n"
    ),
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    ),
    "sensor_msgs/msg/NavSatStatus": (
        "int8 STATUS_NO_FIX=-1\nint8 STATUS_FIX=0\nint8 STATUS_SBAS_FIX=1\nint8 STATUS_GBAS_FIX=2\n"
        "uint16 SERVICE_GPS=1\nuint16 SERVICE_GLONASS=2\nuint16 SERVICE_COMPASS=4\nuint16 SERVICE_GALILEO=8\n"
        "int8 status\nuint16 service\n"
    ),
    "sensor_msgs/msg/NavSatFix": (
        "uint8 COVARIANCE_TYPE_UNKNOWN=0\nuint8 COVARIANCE_TYPE_APPROXIMATED=1\n"
        "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN=2\nuint8 COVARIANCE_TYPE_KNOWN=3\n"
        "std_msgs/Header header\nNavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
        "float64 altitude\nfloat64[9] position_covariance\nuint8 position_covariance_type\n"
    ),
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\n"
        "string child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"
    ),
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    # The two custom messages of the contract; their comments (units) go into the schemas and
    # into the workbench_msgs ROS 2 package (workbench export ros2-package).
    "workbench_msgs/msg/AvoidanceDecision": (
        "# One decision of the expert controller (paper Table I, Algorithm I), at the control rate.\n"
        "std_msgs/Header header\n"
        "uint8 condition  # 0 = clear, 1..15 = Table I condition\n"
        "uint8 group_mask  # ultrasonic groups detecting: bit 0 = group A ... bit 4 = group E\n"
        "float64 theta_m_deg  # steering angle of the decision, deg (negative = right)\n"
        "float64 omega_l  # commanded left drive-wheel speed, rad/s\n"
        "float64 omega_r  # commanded right drive-wheel speed, rad/s\n"
        "float64 omega_o  # centre-point speed, rad/s\n"
        "float64 heading_target_deg  # course the controller steers to, deg\n"
        "float64 speed_scale  # 1 = Table I speeds; below 1 = derated by the stability judgment\n"
        "float64[5] ranges  # fused group ranges A..E the decision saw, m (inf = no echo)\n"
        "string phase  # cruise | avoid | pass | return\n"
    ),
    "workbench_msgs/msg/Stability": (
        "# The dynamic stability index (paper Eq. 5) of one IMU sample, with the Table II limit flags.\n"
        "std_msgs/Header header\n"
        "float64 dse  # Eq. (5) in the configured slope-factor mode (dimensionless); critical 7.26\n"
        "float64[6] terms  # |a_x| |a_y| |a_z| (g), |a_rx| |a_ry| |a_rz| (rad/s^2), paper order\n"
        "float64 slope_deg  # slope the run is on, deg (climb positive)\n"
        "float64 slope_factor  # 1 when the factor is off, beta/beta_max when literal\n"
        "bool exceeded  # dse above the critical value\n"
        "bool over_a_x  # |a_x| above its Table II limit (1 g)\n"
        "bool over_a_y  # |a_y| above 0.8 g\n"
        "bool over_a_z  # |a_z| above 2 g\n"
        "bool over_a_rx  # |a_rx| above 9 rad/s^2\n"
        "bool over_a_ry  # |a_ry| above 13 rad/s^2\n"
        "bool over_a_rz  # |a_rz| above 16 rad/s^2\n"
        "bool over_beta  # slope above 20 deg\n"
    ),
    "workbench_msgs/msg/StabilityAlarm": (
        "# A live alarm of the online DSE: raised when it passes a fraction of the critical value.\n"
        "std_msgs/Header header\n"
        "uint8 level  # 0 clear, 1 warning (80% of critical), 2 critical (100%)\n"
        "float64 dse  # the online DSE that raised or cleared it (dimensionless)\n"
        "float64 fraction  # dse / critical\n"
        "float64 lag_s  # the causal derivative's lag behind the IMU sample, s\n"
        "string text  # what happened, for a person\n"
    ),
}


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str
    frame_id: str
    doc: str
    simulated: bool = True  # the simulator writes it (field-only topics: False)


TOPICS: tuple[Topic, ...] = (
    Topic("/imu", "sensor_msgs/msg/Imu", "base_link", "REP-103 base_link, specific force incl. gravity"),
    Topic("/sonar/a", "sensor_msgs/msg/Range", "sonar_a", "group A (leftmost); no echo = +inf"),
    Topic("/sonar/b", "sensor_msgs/msg/Range", "sonar_b", "group B"),
    Topic("/sonar/c", "sensor_msgs/msg/Range", "sonar_c", "group C (centre)"),
    Topic("/sonar/d", "sensor_msgs/msg/Range", "sonar_d", "group D"),
    Topic("/sonar/e", "sensor_msgs/msg/Range", "sonar_e", "group E (rightmost)"),
    Topic("/tracks/state", "sensor_msgs/msg/JointState", "base_link", "measured drive-wheel speeds, rad/s"),
    Topic("/tracks/cmd", "sensor_msgs/msg/JointState", "base_link", "commanded drive-wheel speeds, rad/s"),
    Topic(
        "/odom",
        "nav_msgs/msg/Odometry",
        "odom",
        "pose in odom, twist in base_link (sim ground truth or field odometry)",
    ),
    Topic("/tf", "tf2_msgs/msg/TFMessage", "odom", "odom -> base_link (REP-105)"),
    Topic("/tf_static", "tf2_msgs/msg/TFMessage", "", "map -> odom, base_link -> imu_link and sonar_a..e"),
    Topic("/expert/decision", "workbench_msgs/msg/AvoidanceDecision", "base_link", "expert decision"),
    Topic("/stability", "workbench_msgs/msg/Stability", "base_link", "DSE per IMU sample"),
    Topic("/cmd_vel", "geometry_msgs/msg/TwistStamped", "base_link", "body velocity command (Twist converted)", False),
    Topic("/gps", "sensor_msgs/msg/NavSatFix", "gps", "GNSS fix", False),
    Topic("/stability/alarm", "workbench_msgs/msg/StabilityAlarm", "base_link", "live DSE alarms (80%, 100%)", False),
)
TOPIC_BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
SONAR_TOPICS = tuple(f"/sonar/{g}" for g in ("a", "b", "c", "d", "e"))
TRACK_JOINTS = ("left", "right")

# Metadata record names and the keys each holds (values are strings, as MCAP requires).
METADATA_RUN = "run"
RUN_KEYS = (
    "run_id",
    "source",  # sim | field
    "scenario",
    "condition",
    "slope_kind",
    "slope_deg",
    "seed",
    "vehicle_config_hash",
    "software_version",
)
METADATA_INGEST = "ingest"
INGEST_KEYS = ("source_file", "sha256", "format", "ingester_version", "integrity_summary")

ATTACHMENT_SCENARIO = "scenario.json"
ATTACHMENT_CONFIG = "vehicle_config.json"
ATTACHMENT_INTEGRITY = "integrity_report.json"


PRIMITIVES = {
    "bool",
    "byte",
    "char",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "float32",
    "float64",
    "string",
}


def resolve_type(name: str, pkg: str) -> str:
    """Full name (``pkg/msg/Name``) of a type reference found in a definition of package ``pkg``."""
    if name == "Header":
        return "std_msgs/msg/Header"
    parts = name.split("/")
    if len(parts) == 1:
        return f"{pkg}/msg/{name}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


# What each analysis needs of the log contract (any one topic of a tuple does): an ingest of a log
# that has none of them says so, and the catalogue lists the contract topics every run has.
ANALYSIS_NEEDS: dict[str, tuple[str, ...]] = {
    "analyze stability / peaks (DSE, Table VI)": ("/imu",),
    "analyze compare / kinematics, twin fit (motion)": ("/odom", "/tracks/state", "/gps"),
    "twin replay / fit (commands)": ("/cmd_vel", "/tracks/cmd"),
}


def analyses_missing(topics: set[str]) -> list[str]:
    """The analyses a run with these contract topics cannot do, each with what it needs."""
    return [f"{name} needs {' or '.join(need)}" for name, need in ANALYSIS_NEEDS.items() if not set(need) & topics]
