//! `fidnet node`: a ROS 2 node (rmw_zenoh protocol, no ROS installation) segmenting the clouds of
//! its input topic.

use std::path::PathBuf;

use clap::Args;

use fidnet::error::Result;
use fidnet::ros::node::{self, NodeOptions};

use crate::args::StreamPipelineArgs;

#[derive(Args)]
pub struct NodeArgs {
    /// Node name; its private namespace `~` is /NAME.
    #[arg(long, default_value = "fidnet")]
    pub name: String,
    /// The input PointCloud2 topic (default ~/input/pointcloud, i.e. /NAME/input/pointcloud).
    #[arg(long)]
    pub input: Option<String>,
    /// ROS domain id (default: $ROS_DOMAIN_ID or 0).
    #[arg(long)]
    pub domain_id: Option<u32>,
    /// Also publish ~/output/pointcloud/filtered without these classes (names or ids, comma-separated).
    #[arg(long)]
    pub filter: Option<String>,
    /// Zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447, the rmw_zenoh router).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable; none by default).
    #[arg(long)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration to start from (endpoints and scouting are still set from the flags).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Exit after this many clouds (default: run until stopped).
    #[arg(long)]
    pub max_clouds: Option<usize>,
    #[command(flatten)]
    pub pipeline: StreamPipelineArgs,
}

pub fn cmd_node(a: &NodeArgs) -> Result<()> {
    let pipe = crate::bag::open_pipeline(&a.pipeline)?;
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
    println!("device     {}", crate::bag::describe(&pipe));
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
