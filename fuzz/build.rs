//! Makes the binary's argument definitions (`src/bin/fidnet/args.rs`) includable by the `cli` target:
//! its inner doc comment (`//!`) is not allowed inside `include!`, so a copy without it goes to
//! OUT_DIR. Including it lets the fuzzer parse exactly the argument definitions the binary ships with.

use std::path::PathBuf;

fn main() {
    let main_rs =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap()).join("../src/bin/fidnet/args.rs");
    println!("cargo:rerun-if-changed={}", main_rs.display());
    let text = std::fs::read_to_string(&main_rs).expect("read ../src/bin/fidnet/args.rs");
    let body: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("//!") && !l.trim_start().starts_with("#!["))
        .map(|l| format!("{l}\n"))
        .collect();
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap()).join("main.rs");
    std::fs::write(out, body).expect("write OUT_DIR/main.rs");
}
