#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| densepcr_fuzz::cdr_detections(data));
