"""The ROS 2 message definitions a run is written with (``.msg`` text, ROS 2 Humble).

An MCAP file of the ``ros2`` profile carries, for each channel, its type's full definition:
the type's own ``.msg`` text, then each type it uses under a ``MSG: pkg/Type`` line after a
line of 80 ``=`` (the form ``ros2 bag record`` writes, which Foxglove, PlotJuggler and
rosbags parse). :func:`full_text` composes it from :data:`DEFINITIONS`, which holds the
standard types used here as ROS 2 Humble defines them (``sensor_msgs/Range`` gained a
``variance`` in Jazzy: a Jazzy reader of these files needs Humble's definition, which the
file carries) and this project's own, ``sspql_msgs``, for the data no standard type fits.
"""

from __future__ import annotations

SEPARATOR = "=" * 80

DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/String": "string data\n",
    "std_msgs/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
    "std_msgs/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/Float64MultiArray": "MultiArrayLayout layout\nfloat64[] data\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose\n",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/PoseWithCovarianceStamped": "std_msgs/Header header\nPoseWithCovariance pose\n",
    "geometry_msgs/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"),
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
    "sensor_msgs/Range": (
        "uint8 ULTRASOUND=0\nuint8 INFRARED=1\nstd_msgs/Header header\nuint8 radiation_type\n"
        "float32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\n"),
    # -- this project's own --
    "sspql_msgs/Blob": (
        "# A colour blob: which object, bearing from the camera axis (rad, left positive),\n"
        "# apparent width (rad), range estimated from it (m)\n"
        "string colour\nfloat64 bearing\nfloat64 size\nfloat64 range\n"),
    "sspql_msgs/BlobArray": (
        "# The blobs of one camera frame (possibly none)\n"
        "std_msgs/Header header\nBlob[] blobs\n"),
    "sspql_msgs/TaskState": (
        "# The box-pushing task at a learning step: its sub-task (search, approach, turn,\n"
        "# push), the full discrete state (0..431: cell * 12 + heading sector, cell = ring *\n"
        "# 12 + bearing sector) and the robot's pose in the task frame (box at the origin,\n"
        "# goal on +x; m, m, rad)\n"
        "std_msgs/Header header\nstring subtask\nint32 state\nint32 ring\nint32 sector\n"
        "int32 heading\nfloat64 x\nfloat64 y\nfloat64 theta\nint64 step\nint64 episode\n"),
    "sspql_msgs/Transition": (
        "# One learning step (s, a, r, s') of a learned sub-task, states in the sub-task's own\n"
        "# numbering (approach: 0..431, turn: 0..23); step counts the run's learning steps\n"
        "std_msgs/Header header\nstring subtask\nint32 state\nint32 action\nstring action_name\n"
        "float64 reward\nint32 next_state\nbool terminated\nint64 step\nint64 episode\n"),
    "sspql_msgs/ActionValues": (
        "# Q(s, a) and the SSP bonus Vssp(s, a) of the state a step led to, one per action\n"
        "std_msgs/Header header\nstring subtask\nint32 state\nstring[] actions\nfloat64[] q\n"
        "float64[] vssp\n"),
    "sspql_msgs/Plan": (
        "# The stochastic shortest path from the current state (full state ids), its Vssp\n"
        "# and its eq. 1 cost (inf: no path)\n"
        "std_msgs/Header header\nint32[] states\nfloat64 value\nfloat64 cost\n"),
    "sspql_msgs/SubtaskEpisode": (
        "# A sub-task episode ended: outcome goal, failed or truncated; learning steps (0 for\n"
        "# the rule sub-tasks) and control ticks\n"
        "std_msgs/Header header\nstring subtask\nint64 episode\nint32 steps\nint32 ticks\n"
        "string outcome\nbool learned\n"),
    "sspql_msgs/TaskEpisode": (
        "# A whole-task episode ended: outcome goal (box truly in the goal), task (the task\n"
        "# believed so), limit or interrupted; learning steps per learned sub-task, control\n"
        "# ticks per sub-task, wall time (s)\n"
        "std_msgs/Header header\nint64 episode\nstring scenario\nstring outcome\nbool success\n"
        "string[] learned\nint32[] steps\nstring[] subtasks\nint32[] ticks\nfloat64 wall_s\n"),
    "sspql_msgs/Graph": (
        "# The learned transition graph of a sub-task: its distinct edges source -> target\n"
        "# (full state ids, any action, self-loops left out)\n"
        "std_msgs/Header header\nstring subtask\nint32[] sources\nint32[] targets\n"),
}
"""Each type's own definition, by ``package/Type``."""

PRIMITIVES = frozenset({
    "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
    "uint64", "float32", "float64", "string",
})


def dependencies(name: str) -> list[str]:
    """The types ``name``'s definition uses, directly or not, each once, in first-use order
    (depth first, as ROS 2 writes them)."""
    found: list[str] = []

    def visit(type_name: str) -> None:
        package = type_name.split("/")[0]
        for line in DEFINITIONS[type_name].splitlines():
            words = line.split("#")[0].split()
            if len(words) < 2 or "=" in line:
                continue
            field_type = words[0].split("[")[0]
            if field_type in PRIMITIVES:
                continue
            used = field_type if "/" in field_type else f"{package}/{field_type}"
            if used not in found:
                found.append(used)
                visit(used)

    visit(name)
    return found


def full_text(name: str) -> str:
    """The definition of ``name`` with every type it uses, as an MCAP ``ros2msg`` schema."""
    parts = [DEFINITIONS[name].rstrip("\n")]
    for used in dependencies(name):
        parts += [SEPARATOR, f"MSG: {used}", DEFINITIONS[used].rstrip("\n")]
    return "\n".join(parts) + "\n"
