//! The iceoryx2 user header: its layout is a cross-language contract (DESIGN.md).
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::mem::{align_of, offset_of, size_of};

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::shm::CloudHeader;
use iceoryx2::prelude::ZeroCopySend;

#[test]
fn layout_is_pinned() {
    assert_eq!(size_of::<CloudHeader>(), 160);
    assert_eq!(align_of::<CloudHeader>(), 8);
    assert_eq!(offset_of!(CloudHeader, stamp_sec), 0);
    assert_eq!(offset_of!(CloudHeader, stamp_nanosec), 4);
    assert_eq!(offset_of!(CloudHeader, sequence), 8);
    assert_eq!(offset_of!(CloudHeader, level), 16);
    assert_eq!(offset_of!(CloudHeader, point_count), 20);
    assert_eq!(offset_of!(CloudHeader, frame_id_len), 24);
    assert_eq!(offset_of!(CloudHeader, frame_id), 28);
    assert_eq!(offset_of!(CloudHeader, object_index), 156);
    assert_eq!(offset_of!(CloudHeader, object_count), 158);
}

#[test]
fn type_name_is_language_neutral() {
    // SAFETY: `type_name` is unsafe only because iceoryx2 trusts it for type matching; reading
    // it has no preconditions.
    #[allow(unsafe_code)]
    let name = unsafe { <CloudHeader as ZeroCopySend>::type_name() };
    assert_eq!(name, "densepcr::CloudHeader");
}

#[test]
fn frame_id_truncates_at_a_char_boundary() {
    let h = CloudHeader::new(Time { sec: 3, nanosec: 4 }, 7, 2, 16384, "camera");
    assert_eq!(h.frame_id(), Some("camera"));
    assert_eq!(
        (h.stamp(), h.sequence, h.level, h.point_count),
        (Time { sec: 3, nanosec: 4 }, 7, 2, 16384)
    );
    let long = "é".repeat(100); // 200 bytes, 2 per char
    let h = CloudHeader::new(Time::default(), 0, 0, 0, &long);
    assert_eq!(h.frame_id_len, 128);
    assert_eq!(h.frame_id(), Some(&long[..128]));
    let odd = format!("a{long}"); // 128 falls inside a char: keep 127 bytes
    assert_eq!(CloudHeader::new(Time::default(), 0, 0, 0, &odd).frame_id_len, 127);
}
