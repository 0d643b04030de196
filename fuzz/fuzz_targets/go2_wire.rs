#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    doggy_fuzz::go2_wire(data);
});
