//! A ROS 2 node speaking rmw_zenoh's protocol (Jazzy and later) with the pure-Rust `zenoh` crate:
//! no ROS installation. It subscribes to the input PointCloud2 topic, segments each cloud with one
//! [`Pipeline`] (one model and, on the GPU, one context for the node's life) and publishes the
//! segmentation, visualization and (optionally) filtered clouds, plus the processing time and the
//! adapter as JSON in a `std_msgs/msg/String` on `~/debug/processing`.
//!
//! The wire format follows rmw_zenoh's design document: data key expressions
//! `<domain>/<topic without the leading slash>/<DDS type name>/<RIHS01 type hash>`, CDR payloads,
//! an attachment per sample (sequence number i64 LE, source timestamp i64 LE, LEB128 length 16,
//! 16-byte GID), and liveliness tokens `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/…`
//! announcing the node and each publisher and subscription to the ROS graph (`ros2 node list`,
//! `ros2 topic list`). QoS: sensor data (keep last 5, best effort, volatile): a 5-deep ring
//! buffer on the input (older clouds are dropped when the node is slower than the sensor) and
//! congestion control "drop" on the outputs.
//!
//! The Zenoh session's endpoints are always explicit (`connect`, `listen`), and multicast
//! scouting and gossip are off: the node only talks to the endpoints it is given (by default the
//! rmw_zenoh router on `tcp/127.0.0.1:7447`).

use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::Serialize;
use serde_json::value::RawValue;
use zenoh::Wait;

use super::pointcloud2::PointCloud2;
use super::topics;
use crate::error::{Error, Result};
use crate::pipeline::Pipeline;

/// The DDS-mangled type name rmw_zenoh puts in key expressions.
pub const POINT_CLOUD2_DDS: &str = "sensor_msgs::msg::dds_::PointCloud2_";
/// `std_msgs/msg/String` mangled.
pub const STRING_DDS: &str = "std_msgs::msg::dds_::String_";
/// rmw_zenoh's QoS string for sensor data: best effort (2), volatile (default), keep last 5.
pub const SENSOR_QOS: &str = "2::,5:,:,:,,";
/// Default QoS (reliable, volatile, keep last 10), for the diagnostics topic.
pub const DEFAULT_QOS: &str = "::,10:,:,:,,";

/// How the node is set up.
#[derive(Clone, Debug)]
pub struct NodeOptions {
    /// Node name (its private namespace `~` is `/<name>`).
    pub name: String,
    /// ROS domain id (`ROS_DOMAIN_ID`).
    pub domain_id: u32,
    /// The input topic (default `~/input/pointcloud`).
    pub input: Option<String>,
    /// Learning classes removed on `~/output/pointcloud/filtered`; None: not published.
    pub filter: Option<Vec<u32>>,
    /// Zenoh endpoints to connect to (e.g. `tcp/127.0.0.1:7447`, the rmw_zenoh router).
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (none by default).
    pub listen: Vec<String>,
    /// A Zenoh configuration file (JSON5) to start from; endpoints and scouting are still set.
    pub zenoh_config: Option<PathBuf>,
    /// Stop after this many clouds (None: run until the process is stopped).
    pub max_clouds: Option<usize>,
}

impl NodeOptions {
    /// Defaults: node `fidnet`, domain 0, the router on `tcp/127.0.0.1:7447`.
    pub fn new() -> NodeOptions {
        NodeOptions {
            name: "fidnet".into(),
            domain_id: 0,
            input: None,
            filter: None,
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
            zenoh_config: None,
            max_clouds: None,
        }
    }

    /// Refuses an input topic that is one of the node's output topics (it would segment its own
    /// output).
    pub fn check_topics(&self) -> Result<()> {
        let input = self.input_topic();
        let outputs = [
            topics::SEGMENTATION,
            topics::VISUALIZATION,
            topics::FILTERED,
            topics::DIAGNOSTICS,
        ];
        match outputs
            .iter()
            .find(|rel| topics::private(&self.name, rel) == input)
        {
            Some(_) => Err(Error::InvalidSetting(format!(
                "the input topic {input} is one of the node's output topics; choose another --input or --name"
            ))),
            None => Ok(()),
        }
    }

    /// The input topic, resolved.
    pub fn input_topic(&self) -> String {
        self.input
            .clone()
            .unwrap_or_else(|| topics::private(&self.name, topics::INPUT))
    }
}

impl Default for NodeOptions {
    fn default() -> Self {
        Self::new()
    }
}

/// rmw_zenoh's data key expression of `topic` (absolute, e.g. `/fidnet/output/…`).
pub fn data_key(domain: u32, topic: &str, dds_type: &str, hash: &str) -> String {
    format!("{domain}/{}/{dds_type}/{hash}", topic.trim_matches('/'))
}

/// rmw_zenoh's name mangling in liveliness tokens: `/` becomes `%`.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// A liveliness token of an entity (`MP` publisher, `MS` subscription) of node `nid`.
#[allow(clippy::too_many_arguments)]
pub fn entity_token(
    domain: u32,
    zid: &str,
    nid: u32,
    eid: u32,
    kind: &str,
    node: &str,
    topic: &str,
    dds_type: &str,
    hash: &str,
    qos: &str,
) -> String {
    format!(
        "@ros2_lv/{domain}/{zid}/{nid}/{eid}/{kind}/%/%/{node}/{}/{dds_type}/{hash}/{qos}",
        mangle(topic)
    )
}

/// The node's own liveliness token.
pub fn node_token(domain: u32, zid: &str, nid: u32, node: &str) -> String {
    format!("@ros2_lv/{domain}/{zid}/{nid}/{nid}/NN/%/%/{node}")
}

/// The 33-byte attachment rmw_zenoh puts on every sample.
pub fn attachment(sequence: i64, timestamp_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&sequence.to_le_bytes());
    a.extend_from_slice(&timestamp_ns.to_le_bytes());
    a.push(16);
    a.extend_from_slice(gid);
    a
}

/// A GID for an entity: the first 16 bytes of the SHA-256 of its liveliness token (rmw_zenoh uses
/// a hash of the token too; only uniqueness matters to subscribers).
pub fn gid_of(token: &str) -> [u8; 16] {
    use sha2::Digest;
    let d = sha2::Sha256::digest(token.as_bytes());
    d[..16].try_into().expect("16 bytes")
}

/// Nanoseconds since the epoch.
pub fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// A `std_msgs/msg/String` in CDR.
pub fn string_cdr(s: &str) -> Vec<u8> {
    let mut w = super::cdr::Writer::new(s.len() + 8);
    w.string(s);
    w.finish()
}

/// A `~/debug/processing` message for a segmented cloud: `{cloud, stamp, points, processing_ms,
/// network_ms, adapter}`.
#[derive(Serialize)]
struct CloudDiagnostics<'a> {
    /// The cloud's number (from 1).
    cloud: usize,
    /// The header stamp in seconds, written exactly (an f64 would round the nanoseconds away).
    stamp: Box<RawValue>,
    points: usize,
    /// Decode to publish, milliseconds (to 0.01 ms).
    processing_ms: f64,
    /// Segmentation alone.
    network_ms: f64,
    /// `GPU: <adapter>` or `CPU reference`.
    adapter: &'a str,
}

/// A `~/debug/processing` message for a dropped cloud: `{cloud, error}`.
#[derive(Serialize)]
struct DroppedCloud<'a> {
    cloud: usize,
    error: &'a str,
}

/// The diagnostics JSON of a segmented cloud ([`CloudDiagnostics`]).
pub(crate) fn diagnostics_json(
    cloud: usize,
    stamp: super::pointcloud2::Time,
    points: usize,
    processing_ms: f64,
    network_ms: f64,
    adapter: &str,
) -> String {
    let hundredths = |ms: f64| (ms * 100.0).round() / 100.0;
    let d = CloudDiagnostics {
        cloud,
        stamp: stamp_seconds(stamp),
        points,
        processing_ms: hundredths(processing_ms),
        network_ms: hundredths(network_ms),
        adapter,
    };
    serde_json::to_string(&d).expect("numbers and a string serialise")
}

/// The diagnostics JSON of a dropped cloud ([`DroppedCloud`]).
pub(crate) fn dropped_json(cloud: usize, error: &str) -> String {
    serde_json::to_string(&DroppedCloud { cloud, error }).expect("a number and a string serialise")
}

/// `sec + nanosec·10⁻⁹` as an exact JSON number (negative seconds and a nanosecond field past 10⁹,
/// which a malformed message may carry, included).
fn stamp_seconds(t: super::pointcloud2::Time) -> Box<RawValue> {
    let ns = i64::from(t.sec) * 1_000_000_000 + i64::from(t.nanosec);
    let sign = if ns < 0 { "-" } else { "" };
    let (whole, frac) = (
        ns.unsigned_abs() / 1_000_000_000,
        ns.unsigned_abs() % 1_000_000_000,
    );
    RawValue::from_string(format!("{sign}{whole}.{frac:09}")).expect("digits are a JSON number")
}

/// Decodes a `std_msgs/msg/String`.
pub fn string_from_cdr(b: &[u8]) -> std::result::Result<String, super::cdr::CdrError> {
    let mut r = super::cdr::Reader::new(b)?;
    Ok(r.string("data")?.to_owned())
}

fn zerr(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Ros(format!("{what}: {e}"))
}

/// A Zenoh configuration with explicit endpoints and no multicast scouting or gossip: the session
/// only talks to `connect` and `listen`.
pub fn zenoh_config(
    connect: &[String],
    listen: &[String],
    base: Option<&std::path::Path>,
) -> Result<zenoh::Config> {
    let mut c = match base {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| zerr("zenoh config", e))?,
        None => zenoh::Config::default(),
    };
    // A list of strings as JSON (which JSON5 reads): serde_json escapes what an endpoint holds.
    let json = |v: &[String]| serde_json::to_string(v).expect("a list of strings serialises");
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| zerr(&format!("zenoh config {k}"), e))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "connect/endpoints", &json(connect))?;
    set(&mut c, "listen/endpoints", &json(listen))?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    Ok(c)
}

/// Opens a Zenoh session (see [`zenoh_config`]).
pub fn open_session(
    connect: &[String],
    listen: &[String],
    base: Option<&std::path::Path>,
) -> Result<zenoh::Session> {
    zenoh::open(zenoh_config(connect, listen, base)?)
        .wait()
        .map_err(|e| zerr("opening the Zenoh session", e))
}

/// What one processed cloud reports.
#[derive(Clone, Debug)]
pub struct NodeScan {
    /// Clouds processed so far (1-based).
    pub count: usize,
    /// Points.
    pub points: usize,
    /// Receive to last publish, milliseconds.
    pub ms: f64,
}

/// A publisher with its rmw_zenoh bookkeeping.
struct RosPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    _token: zenoh::liveliness::LivelinessToken,
}

impl RosPublisher {
    fn put(&mut self, data: Vec<u8>) -> Result<()> {
        self.sequence += 1;
        self.publisher
            .put(data)
            .attachment(attachment(self.sequence, now_ns(), &self.gid))
            .wait()
            .map_err(|e| zerr("publish", e))
    }
}

/// The rmw_zenoh side of a node: its session, its liveliness, and entity ids.
pub struct RosNode {
    /// The Zenoh session.
    pub session: zenoh::Session,
    /// Node name.
    pub name: String,
    /// Domain.
    pub domain: u32,
    zid: String,
    next_id: u32,
    _token: zenoh::liveliness::LivelinessToken,
}

impl RosNode {
    /// Opens the session and announces the node.
    pub fn new(
        name: &str,
        domain: u32,
        connect: &[String],
        listen: &[String],
        base: Option<&std::path::Path>,
    ) -> Result<RosNode> {
        let session = open_session(connect, listen, base)?;
        let zid = session.zid().to_string();
        let token = session
            .liveliness()
            .declare_token(node_token(domain, &zid, 0, name))
            .wait()
            .map_err(|e| zerr("liveliness", e))?;
        Ok(RosNode {
            session,
            name: name.into(),
            domain,
            zid,
            next_id: 1,
            _token: token,
        })
    }

    fn token(&mut self, kind: &str, topic: &str, dds: &str, hash: &str, qos: &str) -> String {
        let eid = self.next_id;
        self.next_id += 1;
        entity_token(
            self.domain,
            &self.zid,
            0,
            eid,
            kind,
            &self.name,
            topic,
            dds,
            hash,
            qos,
        )
    }

    fn publisher(&mut self, topic: &str, dds: &str, hash: &str, qos: &str) -> Result<RosPublisher> {
        let token = self.token("MP", topic, dds, hash, qos);
        let key = data_key(self.domain, topic, dds, hash);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
            .map_err(|e| zerr(&format!("publisher {key}"), e))?;
        let t = self
            .session
            .liveliness()
            .declare_token(token.clone())
            .wait()
            .map_err(|e| zerr("liveliness", e))?;
        Ok(RosPublisher {
            publisher,
            gid: gid_of(&token),
            sequence: 0,
            _token: t,
        })
    }
}

/// Runs the node until `max_clouds` clouds were processed (forever when None). `on_scan` is called
/// after each cloud; `on_ready` once every publisher and the subscription are declared.
pub fn run(
    pipe: &Pipeline,
    opts: &NodeOptions,
    on_ready: &mut dyn FnMut(&str),
    on_scan: &mut dyn FnMut(&NodeScan),
) -> Result<()> {
    opts.check_topics()?;
    let hash = super::typehash::point_cloud2();
    let string_hash = super::typehash::std_string();
    let mut node = RosNode::new(
        &opts.name,
        opts.domain_id,
        &opts.connect,
        &opts.listen,
        opts.zenoh_config.as_deref(),
    )?;
    let private = |rel| topics::private(&opts.name, rel);
    let mut seg = node.publisher(
        &private(topics::SEGMENTATION),
        POINT_CLOUD2_DDS,
        &hash,
        SENSOR_QOS,
    )?;
    let mut vis = node.publisher(
        &private(topics::VISUALIZATION),
        POINT_CLOUD2_DDS,
        &hash,
        SENSOR_QOS,
    )?;
    let mut fil = match &opts.filter {
        Some(_) => Some(node.publisher(
            &private(topics::FILTERED),
            POINT_CLOUD2_DDS,
            &hash,
            SENSOR_QOS,
        )?),
        None => None,
    };
    let mut diag = node.publisher(
        &private(topics::DIAGNOSTICS),
        STRING_DDS,
        &string_hash,
        DEFAULT_QOS,
    )?;
    let input = opts.input_topic();
    let sub_token = node.token("MS", &input, POINT_CLOUD2_DDS, &hash, SENSOR_QOS);
    let key = data_key(opts.domain_id, &input, POINT_CLOUD2_DDS, &hash);
    let sub = node
        .session
        .declare_subscriber(key.clone())
        .with(zenoh::handlers::RingChannel::new(5))
        .wait()
        .map_err(|e| zerr(&format!("subscriber {key}"), e))?;
    let _sub_token = node
        .session
        .liveliness()
        .declare_token(sub_token)
        .wait()
        .map_err(|e| zerr("liveliness", e))?;
    on_ready(&key);
    let adapter = match pipe.gpu_context() {
        Some(ctx) => format!("GPU: {}", ctx.describe()),
        None => "CPU reference".into(),
    };
    let mut count = 0usize;
    while opts.max_clouds.is_none_or(|m| count < m) {
        let sample = match sub.recv_timeout(Duration::from_millis(500)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(e) => return Err(zerr("subscription closed", e)),
        };
        let t = Instant::now();
        let bytes = sample.payload().to_bytes();
        count += 1;
        let source = PathBuf::from(format!("{input}#{count}"));
        let decoded = PointCloud2::from_cdr(&bytes)
            .map_err(|e| e.to_string())
            .and_then(|c| c.to_scan(source.clone()).map(|s| (c, s)));
        let (cloud, scan) = match decoded {
            Ok(v) => v,
            Err(e) => {
                // A bad message is reported and skipped: the node keeps running.
                eprintln!("warning: {input}: cloud {count} dropped: {e}");
                diag.put(string_cdr(&dropped_json(count, &e)))?;
                continue;
            }
        };
        let t_seg = Instant::now();
        let s = match pipe.segment(&scan, false) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("warning: {input}: cloud {count}: {e}");
                continue;
            }
        };
        let seg_ms = t_seg.elapsed().as_secs_f64() * 1e3;
        for (rel, data) in super::bag::output_messages(&cloud, &scan, &s, opts.filter.as_deref()) {
            match rel {
                topics::SEGMENTATION => seg.put(data)?,
                topics::VISUALIZATION => vis.put(data)?,
                _ => {
                    if let Some(f) = fil.as_mut() {
                        f.put(data)?
                    }
                }
            }
        }
        let ms = t.elapsed().as_secs_f64() * 1e3;
        diag.put(string_cdr(&diagnostics_json(
            count,
            cloud.header.stamp,
            scan.points.len(),
            ms,
            seg_ms,
            &adapter,
        )))?;
        on_scan(&NodeScan {
            count,
            points: scan.points.len(),
            ms,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_input_topic_among_the_outputs_is_refused() {
        let mut o = NodeOptions::new();
        o.check_topics().unwrap();
        for rel in [topics::SEGMENTATION, topics::DIAGNOSTICS] {
            o.input = Some(format!("/fidnet/{rel}"));
            let e = o.check_topics().unwrap_err().to_string();
            assert!(e.contains("is one of the node's output topics"), "{e}");
        }
        o.input = Some("/sensing/lidar/top/pointcloud".into());
        o.check_topics().unwrap();
    }

    use super::super::pointcloud2::Time;
    use serde_json::Value;

    /// Quotes, backslashes, a newline in a file name, control characters, DEL and non-ASCII.
    const NASTY: &str = "a\"b\\c\n.bin\t\r\u{0}\u{1}\u{1f}\u{7f} é → 🚗 \u{2028}";

    fn parse(text: &str) -> Value {
        serde_json::from_str(text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
    }

    /// The exact text of a top-level number (serde_json's `Value` would round it to an f64).
    fn raw(text: &str, key: &str) -> String {
        let m: std::collections::HashMap<String, Box<RawValue>> =
            serde_json::from_str(text).unwrap();
        m[key].get().to_string()
    }

    #[test]
    fn diagnostics_round_trip_strings_that_need_escaping() {
        let t = Time { sec: 1, nanosec: 2 };
        let j = parse(&diagnostics_json(1, t, 10, 1.0, 0.5, NASTY));
        assert_eq!(j["adapter"], NASTY);
        let j = parse(&dropped_json(2, NASTY));
        assert_eq!(j["error"], NASTY);
        assert_eq!(j["cloud"], 2);
    }

    /// What the node printed before (its format strings: `{"cloud": N, "stamp": S.NNNNNNNNN,
    /// "points": P, "processing_ms": X.XX, "network_ms": Y.YY, "adapter": "…"}` and `{"cloud": N,
    /// "error": "…"}`), for an ASCII adapter and error: the same keys and values.
    #[test]
    fn diagnostics_keep_the_old_keys() {
        let t = Time {
            sec: 1_700_000_000,
            nanosec: 5,
        };
        let text = diagnostics_json(3, t, 120_000, 12.344, 7.5, "CPU reference");
        let old = r#"{"cloud": 3, "stamp": 1700000000.000000005, "points": 120000,
            "processing_ms": 12.34, "network_ms": 7.50, "adapter": "CPU reference"}"#;
        assert_eq!(parse(&text), parse(old));
        assert_eq!(raw(&text, "stamp"), "1700000000.000000005", "every digit");
        let old = r#"{"cloud": 4, "error": "cloud 4: 3 bytes, too short for a header"}"#;
        let text = dropped_json(4, "cloud 4: 3 bytes, too short for a header");
        assert_eq!(parse(&text), parse(old));
    }

    /// sec + nanosec·10⁻⁹ by hand, where the old `{sec}.{nanosec:09}` was wrong (negative seconds)
    /// or not a time (a nanosecond field past 10⁹, which a malformed message may carry).
    #[test]
    fn stamps_are_exact_decimals() {
        let stamp = |sec, nanosec| {
            let text = diagnostics_json(1, Time { sec, nanosec }, 0, 0.0, 0.0, "");
            raw(&text, "stamp")
        };
        assert_eq!(stamp(0, 0), "0.000000000");
        assert_eq!(stamp(-1, 500_000_000), "-0.500000000");
        assert_eq!(stamp(-2, 0), "-2.000000000");
        assert_eq!(stamp(1, 1_500_000_000), "2.500000000");
        assert_eq!(stamp(i32::MIN, 0), "-2147483648.000000000");
        assert_eq!(stamp(i32::MAX, u32::MAX), "2147483651.294967295");
    }

    /// Endpoints reach Zenoh's JSON5 as a list of strings, escaped: an endpoint comes back from the
    /// configuration as written, and one with a quote (which the old writer dropped) is either kept
    /// as written or refused by name, never changed.
    #[test]
    fn endpoints_are_escaped() {
        let endpoints = |c: &zenoh::Config, key: &str| -> Vec<String> {
            serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
        };
        let connect = vec!["tcp/127.0.0.1:7447".to_string()];
        let listen = vec![
            "tcp/127.0.0.1:7448".to_string(),
            "udp/127.0.0.1:7449".into(),
        ];
        let c = zenoh_config(&connect, &listen, None).unwrap();
        assert_eq!(endpoints(&c, "connect/endpoints"), connect);
        assert_eq!(endpoints(&c, "listen/endpoints"), listen);
        let quoted = vec!["tcp/127.0.0.1:1\"x".to_string()];
        match zenoh_config(&quoted, &[], None) {
            Ok(c) => assert_eq!(endpoints(&c, "connect/endpoints"), quoted),
            Err(e) => assert!(e.to_string().contains("connect/endpoints"), "{e}"),
        }
    }
}
