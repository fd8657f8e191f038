//! REP-2011 type hashes (`RIHS01_<sha256>`), computed from the type description the way
//! `rosidl_generator_type_description` does: the JSON of `{type_description, referenced_type_descriptions}`
//! (referenced types sorted by name, `default_value` removed, Python `json.dumps` with separators
//! `", "` and `": "`), hashed with SHA-256. rmw_zenoh (Jazzy and later) puts the hash in every key
//! expression and liveliness token, and rosbag2 (Jazzy and later) in each channel's
//! `topic_type_hash` metadata.

use serde::Serialize;
use sha2::{Digest, Sha256};

/// `type_description_interfaces/msg/FieldType` ids used by the types here.
pub mod field_type {
    /// A nested message.
    pub const NESTED_TYPE: u8 = 1;
    /// int32
    pub const INT32: u8 = 6;
    /// uint8
    pub const UINT8: u8 = 3;
    /// uint32
    pub const UINT32: u8 = 7;
    /// bool
    pub const BOOLEAN: u8 = 15;
    /// string
    pub const STRING: u8 = 17;
    /// Added to an element type for an unbounded sequence (`T[]`).
    pub const UNBOUNDED_SEQUENCE: u8 = 144;
}

/// One field of a type description: name, FieldType id, nested type name ("" for primitives).
pub type Field = (&'static str, u8, &'static str);

/// A message type: its name and fields.
pub struct TypeDescription {
    /// e.g. `sensor_msgs/msg/PointCloud2`.
    pub type_name: &'static str,
    /// In `.msg` order.
    pub fields: &'static [Field],
}

use field_type::*;

/// `builtin_interfaces/msg/Time`.
pub const TIME: TypeDescription = TypeDescription {
    type_name: "builtin_interfaces/msg/Time",
    fields: &[("sec", INT32, ""), ("nanosec", UINT32, "")],
};
/// `std_msgs/msg/Header`.
pub const HEADER: TypeDescription = TypeDescription {
    type_name: "std_msgs/msg/Header",
    fields: &[
        ("stamp", NESTED_TYPE, "builtin_interfaces/msg/Time"),
        ("frame_id", STRING, ""),
    ],
};
/// `sensor_msgs/msg/PointField`.
pub const POINT_FIELD: TypeDescription = TypeDescription {
    type_name: "sensor_msgs/msg/PointField",
    fields: &[
        ("name", STRING, ""),
        ("offset", UINT32, ""),
        ("datatype", UINT8, ""),
        ("count", UINT32, ""),
    ],
};
/// `sensor_msgs/msg/PointCloud2`.
pub const POINT_CLOUD2: TypeDescription = TypeDescription {
    type_name: "sensor_msgs/msg/PointCloud2",
    fields: &[
        ("header", NESTED_TYPE, "std_msgs/msg/Header"),
        ("height", UINT32, ""),
        ("width", UINT32, ""),
        (
            "fields",
            NESTED_TYPE + UNBOUNDED_SEQUENCE,
            "sensor_msgs/msg/PointField",
        ),
        ("is_bigendian", BOOLEAN, ""),
        ("point_step", UINT32, ""),
        ("row_step", UINT32, ""),
        ("data", UINT8 + UNBOUNDED_SEQUENCE, ""),
        ("is_dense", BOOLEAN, ""),
    ],
};

/// `{type_description, referenced_type_descriptions}` as `rosidl_generator_type_description` hashes it.
#[derive(Serialize)]
struct Hashed<'a> {
    type_description: TypeJson<'a>,
    referenced_type_descriptions: Vec<TypeJson<'a>>,
}

#[derive(Serialize)]
struct TypeJson<'a> {
    type_name: &'a str,
    fields: Vec<FieldJson<'a>>,
}

#[derive(Serialize)]
struct FieldJson<'a> {
    name: &'a str,
    #[serde(rename = "type")]
    field_type: FieldTypeJson<'a>,
}

/// `type_description_interfaces/msg/FieldType` without `default_value` (removed before hashing).
#[derive(Serialize)]
struct FieldTypeJson<'a> {
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: &'a str,
}

impl<'a> TypeJson<'a> {
    fn of(t: &'a TypeDescription) -> Self {
        TypeJson {
            type_name: t.type_name,
            fields: t
                .fields
                .iter()
                .map(|&(name, type_id, nested_type_name)| FieldJson {
                    name,
                    field_type: FieldTypeJson {
                        type_id,
                        capacity: 0,
                        string_capacity: 0,
                        nested_type_name,
                    },
                })
                .collect(),
        }
    }
}

/// Python's `json.dumps` layout: one line, `", "` between items and `": "` after keys.
struct PythonDumps;

impl serde_json::ser::Formatter for PythonDumps {
    fn begin_array_value<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_key<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_value<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b": ")
    }
}

/// The hashed JSON of `main` with its referenced types (given in any order; sorted here).
pub fn hashable_json(main: &TypeDescription, referenced: &[&TypeDescription]) -> String {
    let mut refs: Vec<&&TypeDescription> = referenced.iter().collect();
    refs.sort_by_key(|t| t.type_name);
    let hashed = Hashed {
        type_description: TypeJson::of(main),
        referenced_type_descriptions: refs.into_iter().map(|t| TypeJson::of(t)).collect(),
    };
    let mut out = vec![];
    let mut ser = serde_json::Serializer::with_formatter(&mut out, PythonDumps);
    hashed
        .serialize(&mut ser)
        .expect("names and numbers serialise into memory");
    // serde_json writes valid UTF-8 (the names are ASCII, as `json.dumps` would leave them).
    String::from_utf8(out).expect("serde_json writes UTF-8")
}

/// `RIHS01_` and the lower-case hex SHA-256 of [`hashable_json`].
pub fn rihs01(main: &TypeDescription, referenced: &[&TypeDescription]) -> String {
    let digest = Sha256::digest(hashable_json(main, referenced).as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    format!("RIHS01_{hex}")
}

/// The type hash of `sensor_msgs/msg/PointCloud2` (Jazzy, Kilted, Rolling: the message has not
/// changed since Iron introduced type hashes).
pub fn point_cloud2() -> String {
    rihs01(&POINT_CLOUD2, &[&HEADER, &TIME, &POINT_FIELD])
}

/// The value shipped by the ROS 2 distributions (Jazzy `sensor_msgs/msg/PointCloud2.json`, seen in
/// rmw_zenoh key expressions `…/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198…`); a test checks
/// that [`point_cloud2`] computes it.
pub const POINT_CLOUD2_DOCUMENTED: &str =
    "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5";

/// `std_msgs/msg/String`.
pub const STD_STRING: TypeDescription = TypeDescription {
    type_name: "std_msgs/msg/String",
    fields: &[("data", STRING, "")],
};

/// The type hash of `std_msgs/msg/String`.
pub fn std_string() -> String {
    rihs01(&STD_STRING, &[])
}

/// The value the distributions ship (rmw_zenoh keys `0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66…`).
pub const STD_STRING_DOCUMENTED: &str =
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";
