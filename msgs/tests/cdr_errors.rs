//! Typed errors of the CDR codec.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::cdr::{self, CdrError};
use densepcr_msgs::sensor_msgs::{Image, PointCloud2};

#[test]
fn no_header() {
    assert!(matches!(cdr::decode::<Time>(&[0, 1]), Err(CdrError::NoHeader(2))));
}

#[test]
fn unsupported_encapsulation() {
    // PL_CDR_LE (parameter list, used by XTypes mutable types) is not plain CDR.
    assert!(matches!(
        cdr::decode::<Time>(&[0, 3, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0]),
        Err(CdrError::UnsupportedEncapsulation([0, 3]))
    ));
}

#[test]
fn truncated_message() {
    let raw = common::read_cdr("image_rgb8");
    for cut in [5, 20, raw.len() - 1] {
        assert!(
            matches!(cdr::decode::<Image>(&raw[..cut]), Err(CdrError::Malformed(_))),
            "cut at {cut}"
        );
    }
}

#[test]
fn length_prefix_past_the_end() {
    // An Image whose data length claims 4 GiB: must fail without allocating it.
    let mut raw = common::read_cdr("image_rgb8");
    let len_at = raw.len() - 18 - 4;
    raw[len_at..len_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(cdr::decode::<Image>(&raw), Err(CdrError::Malformed(_))));
}

#[test]
fn trailing_bytes() {
    let mut raw = common::read_cdr("time");
    raw.extend_from_slice(&[0, 0, 0]);
    assert!(cdr::decode::<Time>(&raw).is_ok(), "RTPS padding up to 3 bytes is fine");
    raw.push(0);
    assert!(matches!(cdr::decode::<Time>(&raw), Err(CdrError::TrailingBytes(4))));
}

#[test]
fn size_limit() {
    let raw = common::read_cdr("pointcloud2_16384");
    assert!(matches!(
        cdr::decode_limited::<PointCloud2>(&raw, 1000),
        Err(CdrError::TooLarge { limit: 1000, .. })
    ));
}

#[test]
fn bad_utf8_string() {
    let mut raw = common::read_cdr("header_3");
    let at = raw.len() - 4;
    raw[at] = 0xff;
    assert!(matches!(
        cdr::decode::<densepcr_msgs::std_msgs::Header>(&raw),
        Err(CdrError::Malformed(_))
    ));
}

#[test]
fn encode_into_reuses_buffer() {
    let mut buf = vec![9u8; 100];
    cdr::encode_into(&common::time(), &mut buf).expect("encode");
    assert_eq!(buf, common::read_cdr("time"));
    assert_eq!(
        cdr::encode_payload(&common::time()).expect("encode"),
        common::read_cdr("time")[4..]
    );
}
