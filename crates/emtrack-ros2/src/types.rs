//! The ROS 2 message types emtrack speaks, described as `type_description_interfaces` does, and
//! their RIHS01 type hashes (REP-2011): the SHA-256 of a JSON form of the type's description and
//! of every type it references, which rmw_zenoh puts in every key expression and liveliness
//! token, so a subscriber of another version of a type never decodes our bytes as its own.
//!
//! Jazzy and later compute these hashes; Humble has none, and its rmw_zenoh writes
//! `TypeHashNotSupported` in their place ([`HUMBLE_TYPE_HASH`]).

use sha2::{Digest, Sha256};

/// What Humble's rmw_zenoh writes where a type hash goes.
pub const HUMBLE_TYPE_HASH: &str = "TypeHashNotSupported";

/// A field's type, as `type_description_interfaces/msg/FieldType` numbers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// `byte`.
    Byte,
    /// `int32`.
    Int32,
    /// `uint32`.
    Uint32,
    /// `float64`.
    Float64,
    /// `string` (unbounded).
    String,
    /// Another message type.
    Nested(&'static str),
    /// `T[N]`.
    Array(&'static Field, u64),
    /// `T[]`.
    Sequence(&'static Field),
}

impl Field {
    /// `(type_id, capacity, nested_type_name)` of the description.
    fn describe(&self) -> (u32, u64, &'static str) {
        match *self {
            Field::Nested(name) => (1, 0, name),
            Field::Int32 => (6, 0, ""),
            Field::Uint32 => (7, 0, ""),
            Field::Float64 => (11, 0, ""),
            Field::Byte => (16, 0, ""),
            Field::String => (17, 0, ""),
            // Arrays add 48 to the element's id, unbounded sequences 144.
            Field::Array(element, n) => {
                let (id, _, nested) = element.describe();
                (id + 48, n, nested)
            }
            Field::Sequence(element) => {
                let (id, _, nested) = element.describe();
                (id + 144, 0, nested)
            }
        }
    }
}

/// A message type: its full name (`geometry_msgs/msg/Pose`) and fields in declaration order
/// (constants are not part of the hash).
#[derive(Debug, Clone, Copy)]
pub struct MessageType {
    /// `package/msg/Name`.
    pub name: &'static str,
    /// `(field name, type)`.
    pub fields: &'static [(&'static str, Field)],
}

const COVARIANCE: Field = Field::Array(&Field::Float64, 36);

/// Every type emtrack publishes or subscribes, and every type they reference (Jazzy's
/// definitions: `common_interfaces` and `rcl_interfaces`).
pub const TYPES: &[MessageType] = &[
    MessageType {
        name: "builtin_interfaces/msg/Time",
        fields: &[("sec", Field::Int32), ("nanosec", Field::Uint32)],
    },
    MessageType {
        name: "std_msgs/msg/Header",
        fields: &[
            ("stamp", Field::Nested("builtin_interfaces/msg/Time")),
            ("frame_id", Field::String),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/Point",
        fields: &[
            ("x", Field::Float64),
            ("y", Field::Float64),
            ("z", Field::Float64),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/Vector3",
        fields: &[
            ("x", Field::Float64),
            ("y", Field::Float64),
            ("z", Field::Float64),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/Quaternion",
        fields: &[
            ("x", Field::Float64),
            ("y", Field::Float64),
            ("z", Field::Float64),
            ("w", Field::Float64),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/Pose",
        fields: &[
            ("position", Field::Nested("geometry_msgs/msg/Point")),
            ("orientation", Field::Nested("geometry_msgs/msg/Quaternion")),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/PoseStamped",
        fields: &[
            ("header", Field::Nested("std_msgs/msg/Header")),
            ("pose", Field::Nested("geometry_msgs/msg/Pose")),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/PoseWithCovariance",
        fields: &[
            ("pose", Field::Nested("geometry_msgs/msg/Pose")),
            ("covariance", COVARIANCE),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/PoseWithCovarianceStamped",
        fields: &[
            ("header", Field::Nested("std_msgs/msg/Header")),
            (
                "pose",
                Field::Nested("geometry_msgs/msg/PoseWithCovariance"),
            ),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/Twist",
        fields: &[
            ("linear", Field::Nested("geometry_msgs/msg/Vector3")),
            ("angular", Field::Nested("geometry_msgs/msg/Vector3")),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/TwistWithCovariance",
        fields: &[
            ("twist", Field::Nested("geometry_msgs/msg/Twist")),
            ("covariance", COVARIANCE),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/TwistStamped",
        fields: &[
            ("header", Field::Nested("std_msgs/msg/Header")),
            ("twist", Field::Nested("geometry_msgs/msg/Twist")),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/Transform",
        fields: &[
            ("translation", Field::Nested("geometry_msgs/msg/Vector3")),
            ("rotation", Field::Nested("geometry_msgs/msg/Quaternion")),
        ],
    },
    MessageType {
        name: "geometry_msgs/msg/TransformStamped",
        fields: &[
            ("header", Field::Nested("std_msgs/msg/Header")),
            ("child_frame_id", Field::String),
            ("transform", Field::Nested("geometry_msgs/msg/Transform")),
        ],
    },
    MessageType {
        name: "tf2_msgs/msg/TFMessage",
        fields: &[(
            "transforms",
            Field::Sequence(&Field::Nested("geometry_msgs/msg/TransformStamped")),
        )],
    },
    MessageType {
        name: "nav_msgs/msg/Odometry",
        fields: &[
            ("header", Field::Nested("std_msgs/msg/Header")),
            ("child_frame_id", Field::String),
            (
                "pose",
                Field::Nested("geometry_msgs/msg/PoseWithCovariance"),
            ),
            (
                "twist",
                Field::Nested("geometry_msgs/msg/TwistWithCovariance"),
            ),
        ],
    },
    MessageType {
        name: "diagnostic_msgs/msg/KeyValue",
        fields: &[("key", Field::String), ("value", Field::String)],
    },
    MessageType {
        name: "diagnostic_msgs/msg/DiagnosticStatus",
        fields: &[
            ("level", Field::Byte),
            ("name", Field::String),
            ("message", Field::String),
            ("hardware_id", Field::String),
            (
                "values",
                Field::Sequence(&Field::Nested("diagnostic_msgs/msg/KeyValue")),
            ),
        ],
    },
    MessageType {
        name: "diagnostic_msgs/msg/DiagnosticArray",
        fields: &[
            ("header", Field::Nested("std_msgs/msg/Header")),
            (
                "status",
                Field::Sequence(&Field::Nested("diagnostic_msgs/msg/DiagnosticStatus")),
            ),
        ],
    },
];

/// The description of `name`, if emtrack knows the type.
pub fn find(name: &str) -> Option<&'static MessageType> {
    TYPES.iter().find(|t| t.name == name)
}

/// `geometry_msgs/msg/Pose` → `geometry_msgs::msg::dds_::Pose_`: the type name in rmw_zenoh's
/// key expressions and tokens.
pub fn dds_name(name: &str) -> String {
    let mut parts: Vec<&str> = name.split('/').collect();
    let last = parts.pop().unwrap_or_default();
    let mut out = parts.join("::");
    out.push_str("::dds_::");
    out.push_str(last);
    out.push('_');
    out
}

/// One type's description as JSON, in the form REP-2011 hashes (Python's `json.dumps` with its
/// default separators, keys in the order of the description's fields).
fn describe(t: &MessageType, out: &mut String) {
    out.push_str("{\"type_name\": \"");
    out.push_str(t.name);
    out.push_str("\", \"fields\": [");
    for (i, (name, field)) in t.fields.iter().enumerate() {
        let (id, capacity, nested) = field.describe();
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str(&format!(
            "{{\"name\": \"{name}\", \"type\": {{\"type_id\": {id}, \"capacity\": {capacity}, \
             \"string_capacity\": 0, \"nested_type_name\": \"{nested}\"}}}}"
        ));
    }
    out.push_str("]}");
}

/// Every type `t` references, directly or not, by name.
fn referenced(t: &MessageType, into: &mut std::collections::BTreeSet<&'static str>) {
    for (_, field) in t.fields {
        let (_, _, nested) = field.describe();
        if !nested.is_empty()
            && into.insert(nested)
            && let Some(n) = find(nested)
        {
            referenced(n, into);
        }
    }
}

/// The RIHS01 hash of `name` (`RIHS01_<64 hex digits>`), or `None` for a type emtrack does not
/// describe (or one referencing such a type).
pub fn type_hash(name: &str) -> Option<String> {
    let t = find(name)?;
    let mut refs = std::collections::BTreeSet::new();
    referenced(t, &mut refs);
    let mut json = String::from("{\"type_description\": ");
    describe(t, &mut json);
    json.push_str(", \"referenced_type_descriptions\": [");
    for (i, r) in refs.iter().enumerate() {
        if i > 0 {
            json.push_str(", ");
        }
        describe(find(r)?, &mut json);
    }
    json.push_str("]}");
    let digest = Sha256::digest(json.as_bytes());
    let mut hash = String::from("RIHS01_");
    for b in digest {
        hash.push_str(&format!("{b:02x}"));
    }
    Some(hash)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashes_equal_the_published_jazzy_values() {
        // From `ros2 topic info -v` on Jazzy, as quoted in public issues and documents, and
        // equal to rosbags' `hash_rihs01` (tests/python/ros2_peer.py checks every type).
        assert_eq!(
            type_hash("geometry_msgs/msg/TwistStamped").as_deref(),
            Some("RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64")
        );
        assert_eq!(
            type_hash("geometry_msgs/msg/PoseWithCovarianceStamped").as_deref(),
            Some("RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e")
        );
        assert_eq!(type_hash("sensor_msgs/msg/Image"), None);
    }

    #[test]
    fn every_referenced_type_is_described() {
        for t in TYPES {
            let mut refs = std::collections::BTreeSet::new();
            referenced(t, &mut refs);
            for r in refs {
                assert!(find(r).is_some(), "{} references {r}", t.name);
            }
            assert!(type_hash(t.name).is_some(), "{}", t.name);
        }
    }

    #[test]
    fn dds_names_follow_rmw_zenoh() {
        assert_eq!(
            dds_name("geometry_msgs/msg/PoseWithCovarianceStamped"),
            "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"
        );
    }
}
