//! `ros::bag::read_bag_bytes`: a rosbag2 MCAP as `fidnet bag` reads it (declared sizes checked first,
//! then every record, chunk CRCs, PointCloud2 messages of the topic decoded into scans).
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.mcap");
    match fidnet::ros::bag::read_bag_bytes(data, path, "/points") {
        Ok(scans) => assert!(scans <= data.len()),
        Err(e) => common::check_err(&e, "fuzz.mcap"),
    }
});
