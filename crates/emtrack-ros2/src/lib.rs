//! emtrack on ROS 2, with no ROS install and no bridge: the gateway puts these bytes on its
//! Zenoh session in the layout of ROS 2's Zenoh middleware (`rmw_zenoh`), so `ros2 topic echo`,
//! rviz2 and `ros2 bag` on a machine running rmw_zenoh see emtrack's estimates as topics.
//!
//! - [`cdr`]: the CDR encoding ROS 2 samples use;
//! - [`types`]: the message types' descriptions and RIHS01 type hashes;
//! - [`msgs`]: the messages and their encodings;
//! - [`graph`]: key expressions, liveliness tokens, QoS strings and attachments;
//! - [`convert`]: emtrack's messages as ROS 2 messages, with REP-103/105 frames.
//!
//! Nothing here opens a socket: the crate is pure, tested against PyPI's `rosbags` (an
//! independent CDR and RIHS01 implementation) by `tests/python/ros2_peer.py`.

#![forbid(unsafe_code)]

pub mod cdr;
pub mod convert;
pub mod graph;
pub mod msgs;
pub mod types;
