"""sensor_msgs/PointCloud2 <-> numpy structured arrays: the one module callers import.

It gathers three modules that each build on the reader and on nothing else here:
- :mod:`rbot_msgs_py.pointcloud2_read`: :func:`cloud_to_array` (a read-only view of the message's own buffer;
  every datatype, ``count > 1``, padding, either byte order; organized clouds as ``(height, width)``),
  :func:`cloud_to_xyz`, the colour helpers and :func:`fiducials_from_cloud`; malformed messages raise
  :class:`PointCloudError`;
- :mod:`rbot_msgs_py.pointcloud2_writer`: :func:`create_cloud`, :func:`array_to_cloud`, :func:`create_cloud_xyz`;
- :mod:`rbot_msgs_py.pointcloud2_compat`: sensor_msgs_py's reading interface (``read_points``,
  ``read_points_numpy``, ``read_points_list``), so code written against ``sensor_msgs_py.point_cloud2`` ports by
  changing its import.
"""
from rbot_msgs_py.pointcloud2_compat import read_points, read_points_list, read_points_numpy
from rbot_msgs_py.pointcloud2_read import (
    DATATYPES,
    MAX_FIDUCIAL_ID,
    PointCloudError,
    cloud_to_array,
    cloud_to_xyz,
    dtype_from_fields,
    fiducials_from_cloud,
    pack_rgb,
    unpack_rgb,
    unpack_rgba,
)
from rbot_msgs_py.pointcloud2_writer import array_to_cloud, create_cloud, create_cloud_xyz, fields_from_dtype

__all__ = [
    "PointCloudError", "DATATYPES", "MAX_FIDUCIAL_ID", "dtype_from_fields", "fields_from_dtype", "cloud_to_array",
    "cloud_to_xyz", "unpack_rgb", "unpack_rgba", "pack_rgb", "create_cloud", "create_cloud_xyz", "array_to_cloud",
    "fiducials_from_cloud", "read_points", "read_points_numpy", "read_points_list",
]
