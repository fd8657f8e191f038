//! `fidnet node` between a publisher process and a subscriber process, all speaking rmw_zenoh's
//! protocol over Zenoh, inside a network namespace that has only `lo`: every endpoint is
//! `tcp/127.0.0.1:PORT`, multicast scouting and gossip are off, so nothing can leave the machine.
//! The labels received equal `fidnet segment` on the same points.
//!
//! Run as root (or anywhere `unshare -n` works): the test re-executes itself inside
//! `unshare -n sh -c 'ip link set lo up; …'`. Without that it is skipped with a message, or fails
//! when `FIDNET_REQUIRE_NETNS=1`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fidnet::io::scan::read_scan;
use fidnet::ros::node::{self, POINT_CLOUD2_DDS, STRING_DDS};
use fidnet::ros::pointcloud2::{self, Header, PointCloud2, Time};
use fidnet::ros::typehash;
use zenoh::Wait;

const ENDPOINT: &str = "tcp/127.0.0.1:17447";
const INPUT: &str = "/sensing/lidar/top/pointcloud";
const CLOUDS: usize = 3;
const TIMEOUT: Duration = Duration::from_secs(600);

fn sample() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/sample/000000.bin")
}

/// The interfaces of this process's network namespace.
fn interfaces() -> Vec<String> {
    let dev = std::fs::read_to_string("/proc/self/net/dev").unwrap_or_default();
    dev.lines()
        .skip(2)
        .filter_map(|l| l.split(':').next())
        .map(|s| s.trim().to_string())
        .collect()
}

/// The clouds the publisher sends: the sample, every second point of it, and it mirrored.
fn clouds() -> Vec<Vec<[f32; 4]>> {
    let s = read_scan(&sample(), None).unwrap().points;
    let half: Vec<_> = s.iter().step_by(2).copied().collect();
    let mirrored: Vec<_> = s.iter().map(|p| [p[0], -p[1], p[2], p[3]]).collect();
    vec![s, half, mirrored]
}

fn work_dir() -> PathBuf {
    PathBuf::from(std::env::var("FIDNET_NODE_DIR").expect("FIDNET_NODE_DIR"))
}

fn session() -> zenoh::Session {
    node::open_session(&[ENDPOINT.to_string()], &[], None).expect("zenoh session")
}

fn wait_for(path: &Path, deadline: Instant) {
    while !path.exists() {
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The publisher process: one cloud at a time, the next once the subscriber has the previous.
fn publisher() {
    let dir = work_dir();
    let hash = typehash::point_cloud2();
    let s = session();
    let zid = s.zid().to_string();
    let token = node::entity_token(
        0,
        &zid,
        0,
        1,
        "MP",
        "test_pub",
        INPUT,
        POINT_CLOUD2_DDS,
        &hash,
        node::SENSOR_QOS,
    );
    let _nt = s
        .liveliness()
        .declare_token(node::node_token(0, &zid, 0, "test_pub"))
        .wait()
        .unwrap();
    let _t = s.liveliness().declare_token(token.clone()).wait().unwrap();
    let p = s
        .declare_publisher(node::data_key(0, INPUT, POINT_CLOUD2_DDS, &hash))
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let deadline = Instant::now() + TIMEOUT;
    for (i, pts) in clouds().iter().enumerate() {
        let now = node::now_ns();
        let header = Header {
            stamp: Time {
                sec: (now / 1_000_000_000) as i32,
                nanosec: (now % 1_000_000_000) as u32,
            },
            frame_id: "lidar_top".into(),
        };
        let cloud = pointcloud2::cloud_from_points(header, pts, None, 32);
        p.put(cloud.to_cdr())
            .attachment(node::attachment(i as i64 + 1, now, &node::gid_of(&token)))
            .wait()
            .unwrap();
        println!("published cloud {i}: {} points", pts.len());
        wait_for(&dir.join(format!("seg_{i}.labels")), deadline);
    }
    println!("publisher: {CLOUDS} messages out");
}

/// The subscriber process: the segmentation (by its exact key, type hash included), visualization,
/// filtered and diagnostics topics of the node.
fn subscriber() {
    let dir = work_dir();
    let hash = typehash::point_cloud2();
    let s = session();
    let key = |t: &str| node::data_key(0, t, POINT_CLOUD2_DDS, &hash);
    let seg = s
        .declare_subscriber(key("/fidnet/output/pointcloud/segmentation"))
        .wait()
        .unwrap();
    let vis = s
        .declare_subscriber(key("/fidnet/output/pointcloud/visualization"))
        .wait()
        .unwrap();
    let fil = s
        .declare_subscriber(key("/fidnet/output/pointcloud/filtered"))
        .wait()
        .unwrap();
    let diag = s
        .declare_subscriber(node::data_key(
            0,
            "/fidnet/debug/processing",
            STRING_DDS,
            &typehash::std_string(),
        ))
        .wait()
        .unwrap();
    std::fs::write(dir.join("sub.ready"), b"").unwrap();
    let deadline = Instant::now() + TIMEOUT;
    let (mut nseg, mut nvis, mut nfil, mut ndiag) = (0, 0, 0, 0);
    while nseg < CLOUDS || nvis < CLOUDS || nfil < CLOUDS || ndiag < CLOUDS {
        assert!(
            Instant::now() < deadline,
            "subscriber timed out: {nseg} {nvis} {nfil} {ndiag}"
        );
        if let Ok(Some(sample)) = seg.recv_timeout(Duration::from_millis(10)) {
            let recv = node::now_ns();
            let att = sample
                .attachment()
                .expect("rmw_zenoh attachment")
                .to_bytes()
                .to_vec();
            assert_eq!(att.len(), 33);
            assert_eq!(att[16], 16);
            let b = sample.payload().to_bytes();
            let c = PointCloud2::from_cdr(&b).unwrap();
            let o = c.field("label").unwrap().offset as usize;
            let labels: Vec<u8> = c.point_bytes().flat_map(|p| p[o..o + 4].to_vec()).collect();
            let latency = (recv - c.header.stamp.as_nanos() as i64) as f64 / 1e6;
            println!(
                "received segmentation {nseg}: {} points, latency {latency:.1} ms",
                c.num_points()
            );
            std::fs::write(dir.join(format!("latency_{nseg}")), format!("{latency}")).unwrap();
            std::fs::write(dir.join(format!("seg_{nseg}.labels")), labels).unwrap();
            nseg += 1;
        }
        if let Ok(Some(v)) = vis.recv_timeout(Duration::from_millis(1)) {
            let c = PointCloud2::from_cdr(&v.payload().to_bytes())
                .unwrap()
                .field("rgb")
                .is_some();
            assert!(c);
            nvis += 1;
        }
        if let Ok(Some(f)) = fil.recv_timeout(Duration::from_millis(1)) {
            let c = PointCloud2::from_cdr(&f.payload().to_bytes())
                .unwrap()
                .num_points();
            std::fs::write(dir.join(format!("fil_{nfil}")), format!("{c}")).unwrap();
            nfil += 1;
        }
        if let Ok(Some(d)) = diag.recv_timeout(Duration::from_millis(1)) {
            let text = node::string_from_cdr(&d.payload().to_bytes()).unwrap();
            println!("diagnostics: {text}");
            assert!(
                text.contains("processing_ms") && text.contains("CPU reference"),
                "{text}"
            );
            ndiag += 1;
        }
    }
    println!("subscriber: messages in: {nseg} segmentation, {nvis} visualization, {nfil} filtered, {ndiag} diagnostics");
}

#[test]
fn role_process() {
    match std::env::var("FIDNET_ROLE").as_deref() {
        Ok("pub") => publisher(),
        Ok("sub") => subscriber(),
        _ => {}
    }
}

fn role(name: &str, dir: &Path) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "role_process", "--nocapture", "--test-threads=1"])
        .env("FIDNET_ROLE", name)
        .env("FIDNET_NODE_DIR", dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn role")
}

fn output_of(c: Child) -> String {
    let out = c.wait_with_output().unwrap();
    let s = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "role failed: {s}");
    s
}

/// Waits for the role `c`; once the node has exited (it stops after its last cloud), the role has
/// 30 s to finish, so a node that died early fails the test then instead of after the role's
/// own timeout.
fn output_while_node_runs(mut c: Child, node: &mut Child) -> String {
    let mut deadline = Instant::now() + TIMEOUT;
    let mut node_exit = None;
    while c.try_wait().unwrap().is_none() {
        if node_exit.is_none() {
            node_exit = node.try_wait().unwrap();
            if node_exit.is_some() {
                deadline = deadline.min(Instant::now() + Duration::from_secs(30));
            }
        }
        if Instant::now() > deadline {
            let _ = c.kill();
            panic!("a role was still waiting {node_exit:?} after the node exited (or timed out)");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    output_of(c)
}

/// Kills the children (only the ones this test started) if the test fails half-way.
struct Reaper(Vec<Child>);
impl Drop for Reaper {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn scenario() {
    let dir = std::env::temp_dir().join(format!("fidnet-test-ros-node-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // The offline path: fidnet segment on the same points.
    let mut expected = vec![];
    for (i, pts) in clouds().iter().enumerate() {
        let bin = dir.join(format!("cloud{i}.bin"));
        fidnet::io::scan::write_kitti_bin(&bin, pts).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_fidnet"))
            .args([
                "segment",
                bin.to_str().unwrap(),
                "--device",
                "cpu",
                "--no-eval",
                "--out",
            ])
            .arg(dir.join("offline"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        expected.push(
            fidnet::io::scan::read_labels(&fidnet::io::output::label_path(
                &bin,
                &dir.join("offline"),
            ))
            .unwrap(),
        );
    }
    let mut node = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args([
            "node",
            "--device",
            "cpu",
            "--listen",
            ENDPOINT,
            "--input",
            INPUT,
            "--filter",
            "road,sidewalk",
        ])
        .args(["--max-clouds", &CLOUDS.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start fidnet node");
    let mut lines = BufReader::new(node.stdout.take().unwrap()).lines();
    let mut reaper = Reaper(vec![node]);
    for l in lines.by_ref() {
        let l = l.unwrap();
        println!("node: {l}");
        if l.starts_with("ready") {
            assert!(l.contains(&typehash::point_cloud2()), "{l}");
            break;
        }
    }
    let sub = role("sub", &dir);
    wait_for(
        &dir.join("sub.ready"),
        Instant::now() + Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_millis(500));
    let publ = role("pub", &dir);
    let t = Instant::now();
    let pub_out = output_while_node_runs(publ, &mut reaper.0[0]);
    let sub_out = output_of(sub);
    let mut node = reaper.0.pop().unwrap();
    let node_lines: Vec<String> = lines.map_while(|l| l.ok()).collect();
    assert!(node.wait().unwrap().success(), "node failed");
    print!("{pub_out}{sub_out}");
    for l in &node_lines {
        println!("node: {l}");
    }
    let mut lat = vec![];
    for (i, exp) in expected.iter().enumerate() {
        let got: Vec<u32> = std::fs::read(dir.join(format!("seg_{i}.labels")))
            .unwrap()
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(
            &got, exp,
            "cloud {i}: the node's labels differ from fidnet segment"
        );
        let kept = exp
            .iter()
            .filter(|&&l| !matches!(fidnet::classes::learning_map(l as u16), 9 | 11))
            .count();
        let fil: usize = std::fs::read_to_string(dir.join(format!("fil_{i}")))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(fil, kept, "cloud {i}: filtered cloud");
        lat.push(
            std::fs::read_to_string(dir.join(format!("latency_{i}")))
                .unwrap()
                .parse::<f64>()
                .unwrap(),
        );
    }
    println!(
        "node test: {CLOUDS} clouds in, {CLOUDS}×3 clouds + {CLOUDS} diagnostics out, labels equal fidnet segment; \
         latency per scan (publish → segmentation received, CPU path) {:?} ms; {:.1} s in all",
        lat.iter().map(|l| (l * 10.0).round() / 10.0).collect::<Vec<_>>(),
        t.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn node_between_publisher_and_subscriber() {
    if std::env::var("FIDNET_ROLE").is_ok() {
        return;
    }
    let ifs = interfaces();
    if ifs.iter().all(|i| i == "lo") {
        println!("network namespace with interfaces {ifs:?}: running");
        scenario();
        return;
    }
    // Re-run this test alone inside a fresh network namespace that has only `lo`.
    let exe = std::env::current_exe().unwrap();
    let run = Command::new("unshare")
        .args(["-n", "sh", "-c"])
        .arg("ip link set lo up && exec \"$0\" --exact node_between_publisher_and_subscriber --nocapture --test-threads=1")
        .arg(&exe)
        .output();
    match run {
        Ok(out) if out.status.success() => {
            print!("{}", String::from_utf8_lossy(&out.stdout));
        }
        Ok(out) if String::from_utf8_lossy(&out.stdout).contains("running") => {
            panic!(
                "the node test failed inside the namespace:\n{}\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        other => {
            let why = match other {
                Ok(out) => String::from_utf8_lossy(&out.stderr).into_owned(),
                Err(e) => e.to_string(),
            };
            if std::env::var("FIDNET_REQUIRE_NETNS").as_deref() == Ok("1") {
                panic!("no network namespace (unshare -n): {why}");
            }
            println!("SKIPPED: the node test needs `unshare -n` (root) for a loopback-only namespace: {why}");
        }
    }
}

#[test]
fn keys_and_tokens_follow_rmw_zenoh() {
    let h = typehash::point_cloud2();
    assert_eq!(h, typehash::POINT_CLOUD2_DOCUMENTED);
    assert_eq!(typehash::std_string(), typehash::STD_STRING_DOCUMENTED);
    assert_eq!(
        node::data_key(
            0,
            "/fidnet/output/pointcloud/segmentation",
            POINT_CLOUD2_DDS,
            &h
        ),
        format!("0/fidnet/output/pointcloud/segmentation/sensor_msgs::msg::dds_::PointCloud2_/{h}")
    );
    let t = node::entity_token(
        0,
        "abc",
        0,
        3,
        "MP",
        "fidnet",
        "/fidnet/output/pointcloud/segmentation",
        POINT_CLOUD2_DDS,
        &h,
        node::SENSOR_QOS,
    );
    assert_eq!(t, format!("@ros2_lv/0/abc/0/3/MP/%/%/fidnet/%fidnet%output%pointcloud%segmentation/sensor_msgs::msg::dds_::PointCloud2_/{h}/2::,5:,:,:,,"));
    let a = node::attachment(1, 2, &[7; 16]);
    assert_eq!(a.len(), 33);
    assert_eq!(&a[..8], &1i64.to_le_bytes());
    assert_eq!(a[16], 16);
    assert_eq!(
        node::string_from_cdr(&node::string_cdr("hi")).unwrap(),
        "hi"
    );
}
