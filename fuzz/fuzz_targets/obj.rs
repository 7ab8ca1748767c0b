//! Standalone OBJ (with whatever MTL it names, which will not exist) through the generic loader.
#![no_main]
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| common::load_as("obj", data));
