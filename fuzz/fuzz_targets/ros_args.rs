#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| densepcr_fuzz::ros_args(data));
