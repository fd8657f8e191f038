//! The binary's argument handling: the clap `Cli` of `src/bin/fidnet/args.rs` (compiled here from the same
//! source, see build.rs), then for a command line clap accepts the sensor settings the command would
//! build, and the library's string parsers the flags use. No command is run (they read files and
//! open GPUs); the input is a NUL-separated argument vector.
#![no_main]

use std::ffi::OsStr;
use std::os::unix::ffi::OsStrExt;

use libfuzzer_sys::fuzz_target;

#[allow(dead_code, unused_imports, clippy::all)]
mod bin {
    include!(concat!(env!("OUT_DIR"), "/main.rs"));

    /// Parses `args` as the binary would and, when clap accepts them, builds the sensor settings.
    pub fn check(args: &[&std::ffi::OsStr]) {
        use clap::{CommandFactory, FromArgMatches};
        // Built once (with clap's debug assertions on the definitions), then cloned per input:
        // `Cli::try_parse_from` would rebuild and re-check the whole command every time.
        static COMMAND: std::sync::OnceLock<clap::Command> = std::sync::OnceLock::new();
        let command = COMMAND.get_or_init(|| {
            let mut c = Cli::command();
            c.build();
            c
        });
        let argv = std::iter::once(std::ffi::OsStr::new("fidnet")).chain(args.iter().copied());
        let parsed = command
            .clone()
            .try_get_matches_from(argv)
            .and_then(|m| Cli::from_arg_matches(&m));
        match parsed {
            Ok(cli) => {
                let sensor = match &cli.command {
                    Command::Project(a) => Some(&a.sensor),
                    Command::Verify(a) => Some(&a.sensor),
                    Command::Segment(a) => Some(&a.sensor),
                    Command::Bench(a) => Some(&a.sensor),
                    Command::Train(a) => Some(&a.sensor),
                    _ => None,
                };
                if let Some(s) = sensor {
                    if let Err(e) = s.sensor() {
                        let _ = e.to_string();
                    }
                }
            }
            // Usage errors, --help and --version: rendering them must not panic either.
            Err(e) => {
                let _ = e.render().to_string();
            }
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let args: Vec<&OsStr> = data.split(|&b| b == 0).map(OsStr::from_bytes).collect();
    if args.len() > 64 {
        return;
    }
    bin::check(&args);
    // The library's own parsers for what the flags name.
    for a in &args {
        let Some(s) = a.to_str() else { continue };
        let _ = fidnet::io::scan::ScanFormat::from_name(s);
        let _ = s.parse::<fidnet::stages::postprocess::PostProcess>();
        if let Ok(sensor) = fidnet::sensor::Sensor::preset(s) {
            sensor.validate().expect("a preset is valid");
        }
    }
});
