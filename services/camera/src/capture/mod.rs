//! Live cameras: a V4L2 device ([`v4l2`]) or a command's raw output ([`pipe`]), each read by a
//! thread of its own into [`live::LiveSource`]. What the device hands over is turned into
//! emtrack frames by pure functions ([`format`], [`stamp`]), tested without a camera.

pub mod format;
pub mod live;
pub mod pipe;
pub mod stamp;
pub mod v4l2;

#[cfg(test)]
mod tests;
