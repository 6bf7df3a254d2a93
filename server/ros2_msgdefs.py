"""ROS 2 message definitions (``.msg`` text with dependencies, the ``ros2msg`` schema encoding of MCAP) of the
flight records, so any ROS 2 tool or Foxglove decodes them without the ROS packages installed.

Each definition is the top type's fields followed by ``MSG: pkg/Type`` sections for every nested type, as
``ros2 bag record`` writes them. Detections use vision_msgs 4.x (ROS 2 Humble and later) field for field.
"""

from __future__ import annotations

_SEP = "=" * 80

_TIME = "int32 sec\nuint32 nanosec"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
_POINT = "float64 x\nfloat64 y\nfloat64 z"
_QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z"
_POSE = "Point position\nQuaternion orientation"
_POSE_STAMPED = "std_msgs/Header header\nPose pose"
_TRANSFORM = "Vector3 translation\nQuaternion rotation"
_TRANSFORM_STAMPED = "std_msgs/Header header\nstring child_frame_id\nTransform transform"
_ROI = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify"
_POSE_WITH_COV = "Pose pose\nfloat64[36] covariance"
_DETECTION2D = ("std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox2D bbox\nstring id")
_HYPOTHESIS_WITH_POSE = "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose"
_HYPOTHESIS = "string class_id\nfloat64 score"
_BBOX2D = "Pose2D center\nfloat64 size_x\nfloat64 size_y"
_POSE2D = "Point2D position\nfloat64 theta"
_POINT2D = "float64 x\nfloat64 y"


def _with(top: str, *deps: tuple[str, str]) -> str:
    return "\n".join([top] + [f"{_SEP}\nMSG: {name}\n{text}" for name, text in deps])


_HEADER_DEPS = (("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME))
_POSE_DEPS = (("geometry_msgs/Pose", _POSE), ("geometry_msgs/Point", _POINT), ("geometry_msgs/Quaternion", _QUAT))

MSGDEFS: dict[str, str] = {
    "std_msgs/String": "string data",
    "sensor_msgs/CompressedImage": _with("std_msgs/Header header\nstring format\nuint8[] data", *_HEADER_DEPS),
    "sensor_msgs/Image": _with("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                               "uint8 is_bigendian\nuint32 step\nuint8[] data", *_HEADER_DEPS),
    "sensor_msgs/CameraInfo": _with(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
        "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi",
        *_HEADER_DEPS, ("sensor_msgs/RegionOfInterest", _ROI)),
    "geometry_msgs/PoseStamped": _with(_POSE_STAMPED, *_HEADER_DEPS, *_POSE_DEPS),
    "nav_msgs/Path": _with("std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses", *_HEADER_DEPS,
                           ("geometry_msgs/PoseStamped", _POSE_STAMPED), *_POSE_DEPS),
    "tf2_msgs/TFMessage": _with("geometry_msgs/TransformStamped[] transforms",
                                ("geometry_msgs/TransformStamped", _TRANSFORM_STAMPED), *_HEADER_DEPS,
                                ("geometry_msgs/Transform", _TRANSFORM), ("geometry_msgs/Vector3", _VECTOR3),
                                ("geometry_msgs/Quaternion", _QUAT)),
    "vision_msgs/Detection2DArray": _with(
        "std_msgs/Header header\nDetection2D[] detections", *_HEADER_DEPS,
        ("vision_msgs/Detection2D", _DETECTION2D), ("vision_msgs/ObjectHypothesisWithPose", _HYPOTHESIS_WITH_POSE),
        ("vision_msgs/ObjectHypothesis", _HYPOTHESIS), ("geometry_msgs/PoseWithCovariance", _POSE_WITH_COV),
        *_POSE_DEPS, ("vision_msgs/BoundingBox2D", _BBOX2D), ("vision_msgs/Pose2D", _POSE2D),
        ("vision_msgs/Point2D", _POINT2D)),
}
