"""ROS 2 message definitions of the flight records and the live Foxglove channels (``.msg`` text with its
dependencies: the ``ros2msg`` schema encoding of MCAP), so any ROS 2 tool or Foxglove decodes them without the ROS
packages installed.

Schema names are ROS 2 package resource names (``std_msgs/msg/String``): rosbags, rosbag2 and the MCAP
specification's ``ros2msg`` encoding look types up by them. Each schema's text is the type's own ``.msg`` followed by
one ``MSG: pkg/Type`` section per dependency, depth first, each dependency once, in sorted order at every level: the
layout rosbag2's ``MessageDefinitionCache`` writes. Field lists follow ROS 2 Jazzy (the same as Humble for every type
here); vision_msgs is 4.x. Comments of the upstream ``.msg`` files are left out; constants are kept.
"""

from __future__ import annotations

import re

_SEP = "=" * 80

# The .msg text of every type the records use, by its short name (what a field type and a MSG: line say).
_MSG: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/String": "string data",
    "std_msgs/UInt64": "uint64 data",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose",
    "geometry_msgs/PointStamped": "std_msgs/Header header\nPoint point",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "Vector3 linear\nVector3 angular",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses",
    "nav_msgs/Odometry": ("std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
                          "geometry_msgs/TwistWithCovariance twist"),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "sensor_msgs/Image": ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                          "uint32 step\nuint8[] data"),
    "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify",
    "sensor_msgs/CameraInfo": ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                               "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
                               "uint32 binning_y\nRegionOfInterest roi"),
    "diagnostic_msgs/KeyValue": "string key\nstring value",
    "diagnostic_msgs/DiagnosticStatus": ("byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\n"
                                         "string message\nstring hardware_id\nKeyValue[] values"),
    "diagnostic_msgs/DiagnosticArray": "std_msgs/Header header\nDiagnosticStatus[] status",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
    "visualization_msgs/Marker": (
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\nint32 LINE_LIST=5\n"
        "int32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\n"
        "int32 TRIANGLE_LIST=11\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\ngeometry_msgs/Pose pose\n"
        "geometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\n"
        "bool frame_locked\ngeometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\nstring texture_resource\n"
        "sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n"
        "MeshFile mesh_file\nbool mesh_use_embedded_materials"),
    "visualization_msgs/MarkerArray": "Marker[] markers",
    "vision_msgs/Point2D": "float64 x\nfloat64 y",
    "vision_msgs/Pose2D": "vision_msgs/Point2D position\nfloat64 theta",
    "vision_msgs/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y",
    "vision_msgs/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size",
    "vision_msgs/ObjectHypothesis": "string class_id\nfloat64 score",
    "vision_msgs/ObjectHypothesisWithPose": "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose",
    "vision_msgs/Detection2D": ("std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox2D bbox\n"
                                "string id"),
    "vision_msgs/Detection2DArray": "std_msgs/Header header\nDetection2D[] detections",
    "vision_msgs/Detection3D": ("std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox3D bbox\n"
                                "string id"),
    "vision_msgs/Detection3DArray": "std_msgs/Header header\nDetection3D[] detections",
}

# the types a record's channels carry (their dependencies come along in each schema's text)
TOP_TYPES = ("std_msgs/String", "std_msgs/UInt64", "geometry_msgs/PoseStamped", "geometry_msgs/PointStamped",
             "nav_msgs/Path", "nav_msgs/Odometry", "tf2_msgs/TFMessage", "sensor_msgs/CompressedImage",
             "sensor_msgs/Image", "sensor_msgs/CameraInfo", "diagnostic_msgs/DiagnosticArray",
             "visualization_msgs/MarkerArray", "vision_msgs/Detection2DArray", "vision_msgs/Detection3DArray")

_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
               "int64", "uint64", "string", "wstring"}


def resource_name(short: str) -> str:
    """``std_msgs/String`` -> ``std_msgs/msg/String``."""
    pkg, _, name = short.partition("/")
    return f"{pkg}/msg/{name}"


def dependencies(short: str) -> list[str]:
    """The types ``short``'s fields name directly, as ``pkg/Type``, sorted (how rosbag2 lists them)."""
    pkg = short.split("/")[0]
    deps = set()
    for line in _MSG[short].splitlines():
        fields = line.split("#", 1)[0].split()
        if len(fields) < 2 or "=" in line:  # blank, or a constant (always of a primitive type)
            continue
        base = re.sub(r"\[.*\]$", "", fields[0]).split("<=")[0]
        if base in _PRIMITIVES:
            continue
        deps.add(base if "/" in base else f"{pkg}/{base}")
    return sorted(deps)


def full_text(short: str) -> str:
    """The concatenated definition of ``short``: its text, then every dependency once, depth first."""
    seen: set[str] = set()

    def walk(name: str) -> str:
        out = _MSG[name]
        for dep in dependencies(name):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{_SEP}\nMSG: {dep}\n" + walk(dep)
        return out

    return walk(short) + "\n"


# schema name (pkg/msg/Type) -> concatenated definition
MSGDEFS: dict[str, str] = {resource_name(t): full_text(t) for t in TOP_TYPES}
