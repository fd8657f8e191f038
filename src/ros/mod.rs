//! ROS 2 interop without a ROS installation: `sensor_msgs/msg/PointCloud2` in CDR
//! ([`pointcloud2`], [`cdr`]), REP-2011 type hashes ([`typehash`]), rosbag2 MCAP files in and out
//! ([`bag`], feature `bag`), and a node speaking rmw_zenoh's protocol (`node`, feature `ros`).

pub mod cdr;
pub mod pointcloud2;

#[cfg(feature = "bag")]
pub mod bag;
#[cfg(feature = "bag")]
pub mod declared;
#[cfg(feature = "bag")]
pub mod typehash;

#[cfg(feature = "ros")]
pub mod node;

/// The `.msg` definition of `sensor_msgs/msg/PointCloud2` with its dependencies, as rosbag2
/// stores it in an MCAP schema (encoding `ros2msg`).
pub const POINT_CLOUD2_MSG_DEFINITION: &str = "\
std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool    is_bigendian
uint32  point_step
uint32  row_step
uint8[] data
bool is_dense

================================================================================
MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8  datatype
uint32 count

================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id

================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

/// Output topic names relative to the node (Autoware's segmentation-node convention).
pub mod topics {
    /// Input cloud.
    pub const INPUT: &str = "input/pointcloud";
    /// x, y, z, label, class_id.
    pub const SEGMENTATION: &str = "output/pointcloud/segmentation";
    /// x, y, z, rgb.
    pub const VISUALIZATION: &str = "output/pointcloud/visualization";
    /// The input's points with the chosen classes removed.
    pub const FILTERED: &str = "output/pointcloud/filtered";
    /// Processing time and adapter (diagnostic_msgs-free: a std_msgs/String with JSON).
    pub const DIAGNOSTICS: &str = "debug/processing";

    /// `/<node>/<rel>` (the node's private namespace `~`).
    pub fn private(node: &str, rel: &str) -> String {
        format!("/{}/{rel}", node.trim_matches('/'))
    }
}

/// Parses a comma-separated list of class names or learning ids (0–19) for `--filter`.
pub fn parse_classes(s: &str) -> crate::Result<Vec<u32>> {
    let mut out = vec![];
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let id = match part.parse::<u32>() {
            Ok(v) if (v as usize) < crate::classes::NUM_CLASSES => v,
            Ok(v) => {
                return Err(crate::Error::InvalidSetting(format!(
                    "--filter: class {v} is outside 0..{}",
                    crate::classes::NUM_CLASSES - 1
                )))
            }
            Err(_) => crate::classes::NAMES
                .iter()
                .position(|n| n.eq_ignore_ascii_case(part))
                .ok_or_else(|| {
                    crate::Error::InvalidSetting(format!(
                        "--filter: unknown class `{part}` (classes: {})",
                        crate::classes::NAMES.join(", ")
                    ))
                })? as u32,
        };
        out.push(id);
    }
    Ok(out)
}
