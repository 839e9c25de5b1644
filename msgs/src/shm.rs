//! The iceoryx2 payload: a `[f32]` slice (x y z interleaved) with this user header.
//!
//! The layout is fixed for consumers in C, C++ and Python (iceoryx2's own bindings), so it is
//! `#[repr(C)]` with explicit field order and a type name that does not depend on our crate
//! path. A test pins size, alignment and every offset.

use iceoryx2::prelude::ZeroCopySend;

use crate::builtin_interfaces::Time;

/// Bytes reserved for the frame id.
pub const FRAME_ID_CAPACITY: usize = 128;

/// The user header of every cloud sample. 160 bytes, align 8.
// SAFETY: the derive writes `unsafe impl ZeroCopySend`, whose contract is a self-contained,
// `#[repr(C)]` type with one layout in every process and language: this struct holds only
// integers and a byte array (no pointer, reference or handle), and tests/shm.rs pins its size,
// alignment and every field offset against the layout the C/Python consumers declare. This is
// the only unsafe in the crate, which otherwise forbids it (the lint does not see inside derives).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("densepcr::CloudHeader")]
#[repr(C)]
pub struct CloudHeader {
    /// Stamp of the input image's header.
    pub stamp_sec: i32,
    pub stamp_nanosec: u32,
    /// Counts frames published by this node, from 0.
    pub sequence: u64,
    /// Pyramid level: 0 for the 1024-point cloud, 1 for 4096, 2 for 16384.
    pub level: u32,
    /// Points in the payload (which holds 3 × this many `f32`).
    pub point_count: u32,
    /// Bytes of `frame_id` in use.
    pub frame_id_len: u32,
    /// UTF-8, not NUL-terminated.
    pub frame_id: [u8; FRAME_ID_CAPACITY],
    /// Detections mode (one sample per object): the object's index in the input
    /// `Detection2DArray` (the `id` field of its DDS points). 0 otherwise.
    pub object_index: u16,
    /// Detections mode: objects of this frame (samples with this `sequence`); a frame without
    /// objects sends one sample of 0 points with 0 here. 0 in the centre and roi modes. These
    /// two fields sit in what was the struct's tail padding, so the size stays 160.
    pub object_count: u16,
}

impl Default for CloudHeader {
    fn default() -> Self {
        Self {
            stamp_sec: 0,
            stamp_nanosec: 0,
            sequence: 0,
            level: 0,
            point_count: 0,
            frame_id_len: 0,
            frame_id: [0; FRAME_ID_CAPACITY],
            object_index: 0,
            object_count: 0,
        }
    }
}

impl CloudHeader {
    /// A header; `frame_id` is truncated to 128 bytes at a character boundary.
    pub fn new(stamp: Time, sequence: u64, level: u32, point_count: u32, frame_id: &str) -> Self {
        let mut end = frame_id.len().min(FRAME_ID_CAPACITY);
        while !frame_id.is_char_boundary(end) {
            end -= 1;
        }
        let mut header = Self {
            stamp_sec: stamp.sec,
            stamp_nanosec: stamp.nanosec,
            sequence,
            level,
            point_count,
            frame_id_len: end as u32,
            ..Self::default()
        };
        header.frame_id[..end].copy_from_slice(&frame_id.as_bytes()[..end]);
        header
    }

    pub fn stamp(&self) -> Time {
        Time { sec: self.stamp_sec, nanosec: self.stamp_nanosec }
    }

    /// The frame id, or `None` if another writer put invalid UTF-8 there.
    pub fn frame_id(&self) -> Option<&str> {
        let len = (self.frame_id_len as usize).min(FRAME_ID_CAPACITY);
        std::str::from_utf8(&self.frame_id[..len]).ok()
    }
}
