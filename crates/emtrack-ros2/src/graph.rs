//! How rmw_zenoh lays ROS 2 out on Zenoh (its `docs/design.md` and `liveliness_utils.cpp`):
//!
//! - data: `<domain>/<topic without its leading slash>/<DDS type name>/<type hash>`;
//! - discovery: a liveliness token per node
//!   (`@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`) and per publisher or
//!   subscription (`…/<nid>/<id>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>`),
//!   every name with its slashes replaced by `%` (an empty namespace is `%`);
//! - every sample carries an attachment: its sequence number, its source time and the
//!   publisher's GID ([`Attachment`]).

use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::types;

/// The liveliness admin space of ROS 2 over Zenoh.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// A name with its slashes replaced by `%`, as tokens carry names.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// Why a name cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum NameError {
    /// Not a ROS 2 name (REP/`rcl` rules: letters, digits, `_`, `/` separators).
    #[error("`{0}` is not a ROS 2 name: use letters, digits and `_`, separated by `/`")]
    Invalid(String),
    /// A type without a description here.
    #[error("no description of ROS 2 type `{0}`")]
    UnknownType(String),
}

fn valid_token(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A checked namespace: `/` or `/a/b` (no trailing slash).
pub fn namespace(ns: &str) -> Result<String, NameError> {
    if ns == "/" {
        return Ok(ns.to_owned());
    }
    match ns.strip_prefix('/') {
        Some(rest) if rest.split('/').all(valid_token) => Ok(ns.to_owned()),
        _ => Err(NameError::Invalid(ns.to_owned())),
    }
}

/// A node name: one token.
pub fn node_name(name: &str) -> Result<String, NameError> {
    if valid_token(name) {
        Ok(name.to_owned())
    } else {
        Err(NameError::Invalid(name.to_owned()))
    }
}

/// The fully qualified topic: `name` if absolute, else under `ns`.
pub fn topic(ns: &str, name: &str) -> Result<String, NameError> {
    let full = if name.starts_with('/') {
        name.to_owned()
    } else if ns == "/" {
        format!("/{name}")
    } else {
        format!("{ns}/{name}")
    };
    match full.strip_prefix('/') {
        Some(rest) if rest.split('/').all(valid_token) => Ok(full),
        _ => Err(NameError::Invalid(full)),
    }
}

/// Reliability in rmw's numbering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// `RMW_QOS_POLICY_RELIABILITY_RELIABLE` (1): rmw_zenoh's default.
    Reliable = 1,
    /// `RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT` (2): dropped under congestion.
    BestEffort = 2,
}

/// The QoS a publisher announces. Durability is volatile and history keep-last: the only
/// kinds emtrack offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// History depth.
    pub depth: u32,
}

impl Qos {
    /// Sensor data: best effort, the last 5 (`rclcpp::SensorDataQoS`).
    pub const SENSOR_DATA: Qos = Qos {
        reliability: Reliability::BestEffort,
        depth: 5,
    };

    /// The token's QoS component: each policy empty where it is rmw_zenoh's default (reliable,
    /// volatile, keep-last 42, infinite deadline, lifespan and lease, automatic liveliness).
    pub fn keyexpr(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => String::new(),
            r => (r as u8).to_string(),
        };
        let depth = if self.depth == 42 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}::,{depth}:,:,:,,")
    }
}

/// One ROS 2 node on a Zenoh session.
#[derive(Debug, Clone)]
pub struct Node {
    /// Domain id.
    pub domain: u32,
    /// The session's Zenoh id, as Zenoh prints it.
    pub zid: String,
    /// Namespace (`/` for none).
    pub namespace: String,
    /// Node name.
    pub name: String,
    /// Security enclave (`/` for none).
    pub enclave: String,
}

/// Entity ids: the node is 0, its publishers and subscriptions count from 1.
const NODE_ID: u32 = 0;

impl Node {
    fn prefix(&self, id: u32, kind: &str) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{NODE_ID}/{id}/{kind}/{}/{}/{}",
            self.domain,
            self.zid,
            mangle(&self.enclave),
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// The node's liveliness token.
    pub fn token(&self) -> String {
        self.prefix(NODE_ID, "NN")
    }

    /// Publisher `id` (≥ 1) of `type_name` on the fully qualified `topic`.
    pub fn publisher(
        &self,
        id: u32,
        topic: &str,
        type_name: &str,
        qos: Qos,
    ) -> Result<Endpoint, NameError> {
        self.endpoint(id, "MP", topic, type_name, qos)
    }

    /// Subscription `id` (≥ 1) of `type_name` on the fully qualified `topic`.
    pub fn subscription(
        &self,
        id: u32,
        topic: &str,
        type_name: &str,
        qos: Qos,
    ) -> Result<Endpoint, NameError> {
        self.endpoint(id, "MS", topic, type_name, qos)
    }

    fn endpoint(
        &self,
        id: u32,
        kind: &str,
        topic: &str,
        type_name: &str,
        qos: Qos,
    ) -> Result<Endpoint, NameError> {
        let hash =
            types::type_hash(type_name).ok_or_else(|| NameError::UnknownType(type_name.into()))?;
        let dds = types::dds_name(type_name);
        let key = format!(
            "{}/{}/{dds}/{hash}",
            self.domain,
            topic.trim_start_matches('/')
        );
        let token = format!(
            "{}/{}/{}/{}/{}",
            self.prefix(id, kind),
            mangle(topic),
            mangle(&dds),
            mangle(&hash),
            qos.keyexpr()
        );
        // Any 16 bytes unique to the endpoint make a GID (rmw_zenoh hashes the token with
        // XXH3-128; a subscriber only compares GIDs).
        let digest = Sha256::digest(token.as_bytes());
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&digest[..16]);
        Ok(Endpoint {
            key,
            token,
            type_hash: hash,
            gid,
        })
    }
}

/// A publisher's or subscription's names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    /// The data key expression.
    pub key: String,
    /// Its liveliness token.
    pub token: String,
    /// RIHS01 hash of its type.
    pub type_hash: String,
    /// Its GID (in every attachment of a publisher).
    pub gid: [u8; 16],
}

/// Why an attachment is refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum AttachmentError {
    /// Not the 33 bytes of rmw_zenoh's layout.
    #[error("attachment of {0} bytes: rmw_zenoh's is 33 (i64 sequence, i64 time, 16-byte GID)")]
    Length(usize),
    /// The GID's length prefix is not 16.
    #[error("attachment GID length {0}, expected 16")]
    GidLength(u8),
}

/// The attachment on every rmw_zenoh sample, in zenoh-ext's serialisation: the sequence number
/// (`i64` LE), the source time (`i64` LE, ns since the UNIX epoch), then the GID as a sequence
/// (its length 16 as one LEB128 byte, then the bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per publisher, from 1.
    pub sequence: i64,
    /// When the sample was published, ns since the UNIX epoch.
    pub source_time_ns: i64,
    /// The publisher's GID.
    pub gid: [u8; 16],
}

impl Attachment {
    /// Its 33 bytes.
    pub fn to_bytes(&self) -> [u8; 33] {
        let mut b = [0u8; 33];
        b[..8].copy_from_slice(&self.sequence.to_le_bytes());
        b[8..16].copy_from_slice(&self.source_time_ns.to_le_bytes());
        b[16] = 16;
        b[17..].copy_from_slice(&self.gid);
        b
    }

    /// Parses one, refusing any other length or layout.
    pub fn parse(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let b: &[u8; 33] = bytes
            .try_into()
            .map_err(|_| AttachmentError::Length(bytes.len()))?;
        if b[16] != 16 {
            return Err(AttachmentError::GidLength(b[16]));
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&b[..8]);
        let mut time = [0u8; 8];
        time.copy_from_slice(&b[8..16]);
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&b[17..]);
        Ok(Self {
            sequence: i64::from_le_bytes(seq),
            source_time_ns: i64::from_le_bytes(time),
            gid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node() -> Node {
        Node {
            domain: 0,
            zid: "c2b1a0".into(),
            namespace: "/emtrack".into(),
            name: "gateway".into(),
            enclave: "/".into(),
        }
    }

    #[test]
    fn keys_and_tokens_are_laid_out_as_rmw_zenoh_lays_them_out() {
        let n = node();
        assert_eq!(n.token(), "@ros2_lv/0/c2b1a0/0/0/NN/%/%emtrack/gateway");
        let p = n
            .publisher(
                1,
                "/emtrack/target0/pose",
                "geometry_msgs/msg/PoseWithCovarianceStamped",
                Qos::SENSOR_DATA,
            )
            .expect("known type");
        assert_eq!(
            p.key,
            format!(
                "0/emtrack/target0/pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/{}",
                p.type_hash
            )
        );
        assert_eq!(
            p.token,
            format!(
                "@ros2_lv/0/c2b1a0/0/1/MP/%/%emtrack/gateway/%emtrack%target0%pose/\
                 geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/{}/2::,5:,:,:,,",
                p.type_hash
            )
        );
        // rmw_zenoh splits a token at '/' into 13 parts, none empty.
        let parts: Vec<&str> = p.token.split('/').collect();
        assert_eq!(parts.len(), 13);
        assert!(parts.iter().all(|s| !s.is_empty()));
        let reliable = Qos {
            reliability: Reliability::Reliable,
            depth: 42,
        };
        assert_eq!(reliable.keyexpr(), "::,:,:,:,,");
        assert!(
            n.publisher(2, "/x", "sensor_msgs/msg/Image", reliable)
                .is_err()
        );
    }

    #[test]
    fn names_are_checked() {
        assert_eq!(
            topic("/emtrack", "target0/pose").as_deref(),
            Ok("/emtrack/target0/pose")
        );
        assert_eq!(
            topic("/emtrack", "/diagnostics").as_deref(),
            Ok("/diagnostics")
        );
        assert_eq!(topic("/", "cmd_vel").as_deref(), Ok("/cmd_vel"));
        for bad in ["pose/", "a//b", "9lives", "a-b", ""] {
            assert!(topic("/emtrack", bad).is_err(), "{bad}");
        }
        assert!(namespace("emtrack").is_err());
        assert!(namespace("/emtrack/").is_err());
        assert!(namespace("/").is_ok());
        assert!(node_name("gate way").is_err());
    }

    #[test]
    fn an_attachment_is_33_bytes_and_a_malformed_one_is_refused() {
        let a = Attachment {
            sequence: 7,
            source_time_ns: 1_766_300_000_000_000_001,
            gid: [9; 16],
        };
        let b = a.to_bytes();
        assert_eq!(b[0], 7);
        assert_eq!(b[16], 16);
        assert_eq!(Attachment::parse(&b), Ok(a));
        assert_eq!(
            Attachment::parse(&b[..32]),
            Err(AttachmentError::Length(32))
        );
        let mut wrong = b;
        wrong[16] = 12;
        assert_eq!(
            Attachment::parse(&wrong),
            Err(AttachmentError::GidLength(12))
        );
    }
}
