//! `fidnet node`: a ROS 2 node (rmw_zenoh protocol, no ROS installation) segmenting the clouds of
//! its input topic.

use fidnet::error::Result;
use fidnet::ros::node::{self, NodeOptions};

use crate::args::NodeArgs;
use crate::open::{describe, open_stream_pipeline};

pub fn cmd_node(a: &NodeArgs) -> Result<()> {
    let pipe = open_stream_pipeline(&a.pipeline)?;
    let mut opts = NodeOptions::new();
    opts.name = a.name.clone();
    opts.input = a.input.clone();
    opts.domain_id = match a.domain_id {
        Some(d) => d,
        None => std::env::var("ROS_DOMAIN_ID")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0),
    };
    opts.filter = a
        .filter
        .as_deref()
        .map(fidnet::ros::parse_classes)
        .transpose()?;
    if !a.connect.is_empty() || !a.listen.is_empty() {
        opts.connect = a.connect.clone();
    }
    opts.listen = a.listen.clone();
    opts.zenoh_config = a.zenoh_config.clone();
    opts.max_clouds = a.max_clouds;
    println!("device     {}", describe(&pipe));
    println!(
        "node       /{} (domain {}), connect {:?}, listen {:?}, multicast scouting off",
        opts.name, opts.domain_id, opts.connect, opts.listen
    );
    node::run(
        &pipe,
        &opts,
        &mut |key| {
            println!("ready      subscribed to {key}");
        },
        &mut |s| {
            println!("cloud {}   {} points, {:.1} ms", s.count, s.points, s.ms);
        },
    )
}
