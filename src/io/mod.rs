//! File formats, one module per format. Every reader treats its input as hostile: errors name the
//! file and the problem, counts are checked against the bytes that are there before allocating.

pub mod atomic;
pub mod bvh;
pub mod bytes;
pub mod calib;
pub mod depth;
pub mod glb;
pub mod ground_truth;
pub mod joint_map;
pub mod k4a_mkv;
pub mod model;
pub mod obj;
pub mod oni;
pub mod openpose;
pub mod ply;
pub mod realsense_bag;
pub mod recording;
pub mod sequence;
pub mod tracker_csv;
pub mod tri;
pub mod tum;

/// What the recording readers read from: a file, or bytes already in memory (a fuzzer's input, a
/// test's), behind one type so both take the same code path and give the same messages.
pub trait Source: std::io::Read + std::io::Seek + Send {}

impl<T: std::io::Read + std::io::Seek + Send> Source for T {}

/// Bytes in memory as a [`Source`], with their length (what a file's metadata gives the path
/// readers).
pub(crate) fn in_memory(bytes: Vec<u8>) -> (Box<dyn Source>, u64) {
    let len = bytes.len() as u64;
    (Box::new(std::io::Cursor::new(bytes)), len)
}
