//! Mitsuba XML through the generic loader (an `.xml` whose root is `<scene version=…>`).
#![no_main]
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| common::load_as("xml", data));
