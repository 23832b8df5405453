//! Closed loop: every SITL scenario for both autopilots (in simulated time), a whole `talus demo`
//! survey over loopback UDP recorded and replayed twice to the same bytes, `talus fly` against
//! `talus sim-fc` as separate processes, and (feature `interop`) pymavlink as an independent ground
//! station.

use crate::support::{run, tmp};
use talus_data::Micros;
use talus_fly::vehicle::Autopilot;
use talus_sim::scenario;

fn fly(name: &str) -> Vec<scenario::Outcome> {
    let _one = crate::support::exclusive();
    let mut outcomes = Vec::new();
    for kind in [Autopilot::ArduPilot, Autopilot::Px4] {
        let s = scenario::scenario(name, kind).unwrap();
        let o = scenario::run(&s, |_| {}).unwrap();
        let rows: Vec<String> = o
            .heaps
            .iter()
            .map(|h| {
                let v = h.reports.first().map_or(f64::NAN, |r| r.volume_m3);
                let truth = h.truth_at_report_m3.first().copied().unwrap_or(h.truth_m3);
                format!("heap {}: {:+.2} %", h.id, 100.0 * (v - truth) / truth)
            })
            .collect();
        eprintln!("{name}/{}: {}; last report {:?} s", kind.name(), rows.join(", "), o.last_report_s);
        assert!(o.passed(), "{name}/{}: {:?}\n{}", kind.name(), o.violations, o.log.join("\n"));
        // The companion never commands what only the pilot may (arm, take off, change mode).
        assert!(o.log.iter().all(|l| !l.contains("MAV_CMD_COMPONENT_ARM")));
        if name == "takeover" {
            assert!(o.takeover_stop_s.is_some_and(|d| d <= 0.1 + 1e-9), "{:?}", o.takeover_stop_s);
        }
        if name == "link-drop" {
            // The companion notices the outage within its link timeout (0.5 s) and one setpoint period.
            assert!(o.link_drop_stop_s.is_some_and(|d| d <= 0.6 + 1e-9), "{:?}", o.link_drop_stop_s);
        }
        if name == "fence" {
            assert!(o.max_dist_m <= 7.5, "{}", o.max_dist_m);
        }
        outcomes.push(o);
    }
    outcomes
}

#[test]
fn sitl_single() {
    fly("single");
}
#[test]
fn sitl_yard() {
    fly("yard");
}
#[test]
fn sitl_takeover() {
    fly("takeover");
}
/// The operator stops the survey while the vehicle flies toward a heap: the companion brakes (zero
/// setpoints until still), so the vehicle is nearly still a second later, not coasting on for
/// ArduCopter's GUID_TIMEOUT; started again, the survey finishes.
#[test]
fn sitl_stop() {
    for o in fly("stop") {
        let fast = o.stops.iter().filter(|s| s.speed_ms > 0.5).count();
        assert!(fast >= 1, "{}: no stop at speed was exercised: {:?}", o.kind.key(), o.stops);
    }
}
/// The camera delivers nothing for 3 s while the vehicle moves: the companion holds, not goes silent.
#[test]
fn sitl_camera_stall() {
    for o in fly("camera-stall") {
        let fast = o.stops.iter().filter(|s| s.speed_ms > 0.5).count();
        assert!(fast >= 1, "{}: no stop at speed was exercised: {:?}", o.kind.key(), o.stops);
        assert!(o.statustexts.iter().any(|t| t.contains("no fresh camera frame")), "{:?}", o.statustexts);
    }
}
/// A pile taller than the 6 m hold height leaves room for, and wider than the view: the companion
/// climbs to keep TAL_MIN_CLEAR (2 m) above the highest surface in view, climbs further to fit the
/// pile in view, and measures it; the clearance is held against the simulator's true surface.
#[test]
fn sitl_tall_pile() {
    for o in fly("tall-pile") {
        eprintln!("tall-pile/{}: closest to the true surface {:.2} m", o.kind.key(), o.min_clearance_m);
        assert!(o.min_clearance_m >= 1.7, "{}", o.min_clearance_m);
        assert!(o.statustexts.iter().any(|t| t.contains("larger than the view")), "{:?}", o.statustexts);
    }
}
/// `big-pile` (a 362 m3 cone wider than the view, 0.05 m/sqrt(s) drift, `TAL_PATTERN_EN` 1), both
/// autopilots: the companion chooses a coverage pattern, flies it to the end taking each frame at rest,
/// measures its frames as one mosaic and reports it once within 2 %, and the vehicle is safe
/// throughout: clearance to the true surface, every stop braked, no setpoint outside the allowed
/// conditions, the distance bound.
#[test]
fn sitl_big_pile_pattern_flies_safely() {
    let _one = crate::support::exclusive();
    for kind in [Autopilot::ArduPilot, Autopilot::Px4] {
        let s = scenario::scenario("big-pile", kind).unwrap();
        let key = kind.key();
        let dir = crate::support::tmp(&format!("big-pile-{key}"));
        let o = scenario::run_with(&s, |_| {}, |opts| opts.record = Some(dir.clone())).unwrap();
        let texts = o.statustexts.join("\n");
        eprintln!("big-pile/{key}: closest {:.2} m, farthest {:.1} m\n{texts}", o.min_clearance_m, o.max_dist_m);
        for said in ["flying a pattern over it", "pattern flown"] {
            assert!(texts.contains(said), "{key}: never said {said:?}\n{texts}");
        }
        // Measured as a mosaic: reported with its registration, or refused saying why.
        assert!(texts.contains("talus: mosaic of") || texts.contains("mosaic refused"), "{key}\n{texts}");
        assert!(o.violations.is_empty(), "{key}: {:?}", o.violations);
        assert!(o.min_clearance_m >= 1.7, "{key}: {:.2} m", o.min_clearance_m);
        assert!(!o.stops.is_empty() && o.stops.iter().all(|st| st.after_1s_ms < 0.15), "{key}: {:?}", o.stops);
        assert_eq!((o.fc_outside_moving, o.fc_while_disarmed, o.fc_rejected), (0, 0, 0), "{key}");
        // The recording keeps the pattern; `talus measure` of it registers the same frames alike (the
        // flight's STATUSTEXT: frames used and rejected, residual, largest correction) and gives the
        // volume the flight reported, or refuses it alike. The volume to 0.5 %: the SITL's companion
        // takes its simulated camera's noise as uncorrelated, which camera.json cannot say, so the
        // measurement of the recording counts the default correlation.
        assert_eq!(o.patterns.len(), 1, "{key}: {:?}", o.patterns.iter().map(|p| &p.outcome).collect::<Vec<_>>());
        // Every frame of the pattern was taken at rest, not braking into its stop: the attitude the
        // FC reported at each capture leans less than 3 degrees (0.5 m/s^2; braking leans 20).
        let lean_deg = o.patterns[0]
            .frames
            .iter()
            .map(|f| f.attitude_rad[0].hypot(f.attitude_rad[1]).to_degrees())
            .fold(0.0, f64::max);
        assert!(lean_deg < 3.0, "{key}: a frame taken leaning {lean_deg:.1} deg");
        let out = crate::support::talus().args(["measure", "--json"]).arg(&dir).output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let reported = o.heaps[0].reports.first().map(|r| r.volume_m3);
        match reported {
            Some(v) => {
                assert!(out.status.success(), "{key}: {}", String::from_utf8_lossy(&out.stderr));
                let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
                let p = &j["patterns"][0];
                let offline = p["report"]["heaps"][0]["volume_m3"].as_f64().unwrap();
                assert!((offline - v).abs() <= 0.005 * v, "{key}: offline {offline} m3, in flight {v} m3");
                assert_eq!(p["in_flight"], "reported", "{key}");
                let m = &p["report"]["mosaic"];
                let line = format!(
                    "talus: mosaic of {} frames ({} rejected), residual {:.3} m, largest correction {:.2} m",
                    m["frames_used"],
                    m["frames_rejected"].as_array().map_or(0, |a| a.len()),
                    m["residual_m"].as_f64().unwrap(),
                    m["max_shift_m"].as_f64().unwrap()
                );
                assert!(texts.contains(&line), "{key}: offline {line:?}\n{texts}");
            }
            None => {
                // Refused alike: the recording's measurement names the same reason.
                assert!(out.status.success(), "{key}: {}", String::from_utf8_lossy(&out.stderr));
                let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
                let why = j["patterns"][0]["refused"].as_str().unwrap_or_default().to_string();
                let flown = &o.patterns[0].outcome;
                assert!(
                    !why.is_empty() && flown.contains(why.split(':').nth(1).unwrap_or(&why).trim()),
                    "{key}: offline {why:?}, in flight {flown:?}"
                );
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
/// A windrow 40 m long lying 20 degrees off the heading: the pattern follows it (a grid over its box
/// flew 80-100 stops and gave up at `TAL_PATTERN_S`) and one mosaic is reported within 2 %, within
/// the distance bound and the clearance, for both autopilots.
#[test]
fn sitl_long_windrow() {
    for o in fly("long-windrow") {
        let texts = o.statustexts.join("\n");
        for said in ["flying a pattern over it", "pattern flown"] {
            assert!(texts.contains(said), "never said {said:?}\n{texts}");
        }
        assert_eq!(o.patterns.len(), 1, "{texts}");
        let frames = o.patterns[0].frames.len();
        assert!((20..60).contains(&frames), "{frames} frames\n{texts}");
        assert!(o.min_clearance_m >= 1.7, "{:.2} m", o.min_clearance_m);
    }
}
#[test]
fn sitl_link_drop() {
    fly("link-drop");
}
#[test]
fn sitl_lossy() {
    fly("lossy");
}
#[test]
fn sitl_half_view() {
    fly("half-view");
}
#[test]
fn sitl_wind() {
    fly("wind");
}
#[test]
fn sitl_fence() {
    fly("fence");
}
/// TAL_MONITOR: one heap fed at 20 m3/h, held over for a minute. The scenario's own checks hold every
/// volume to 2 % of the truth at its time and the last rate to 5 %; here, the telemetry QGC sees.
#[test]
fn sitl_monitor() {
    for o in fly("monitor") {
        monitor_telemetry(&o);
    }
}

fn monitor_telemetry(o: &scenario::Outcome) {
    let rates: Vec<f32> = o.named_values.iter().filter(|(n, _)| n == "HEAP_RATE").map(|(_, v)| *v).collect();
    let sigmas: Vec<f32> = o.named_values.iter().filter(|(n, _)| n == "HEAP_RSIG").map(|(_, v)| *v).collect();
    assert!(rates.len() >= 10 && sigmas.len() == rates.len(), "{rates:?}");
    let last = *rates.last().unwrap();
    assert!((last - 20.0).abs() < 1.0, "HEAP_RATE {last} m3/h, truth 20");
    assert!(sigmas.iter().all(|&s| s > 0.0 && s.is_finite()));
    let growing: Vec<&String> = o.statustexts.iter().filter(|t| t.contains("growing")).collect();
    assert!(!growing.is_empty() && growing.len() <= 5, "{:?}", o.statustexts);
}

/// What the companion sends in a SITL flight never includes arming, take-off or mode commands.
#[test]
#[allow(deprecated)] // SET_MODE is superseded, and must still never be sent
fn the_companion_never_arms_takes_off_or_changes_mode() {
    use mavlink::dialects::common::{MavCmd, MavMessage};
    use talus_fly::codec::Decoder;
    use talus_sim::fc::{SimFc, SimFcConfig};
    let s = scenario::scenario("single", Autopilot::Px4).unwrap();
    let cam = talus_sim::camera::sitl_camera();
    let mut c = scenario::sitl_companion(&cam, talus_fly::params::Params::default()).unwrap();
    let mut fc = SimFc::new(SimFcConfig::new(Autopilot::Px4), Box::new(|_, _| 0.0));
    fc.place(0, [0.0, 0.0, -6.0]);
    fc.arm(0);
    let mut d = Decoder::new(None);
    let mut sent = Vec::new();
    let mut t = 0u64;
    let bytes = fc.gcs_command(0, MavCmd::MAV_CMD_USER_1, 1, 191);
    c.on_bytes(Micros(0), &bytes);
    while t < 8_000_000 {
        t += 10_000;
        fc.step(t);
        for p in fc.poll(t) {
            for r in c.on_bytes(Micros(t), &p) {
                sent.extend(d.push(&r));
                fc.on_bytes(t, &r);
            }
        }
        if t.is_multiple_of(200_000) {
            let pose = talus_sim::camera::camera_pose(fc.truth.pos_ned_m, fc.truth.attitude_rad);
            for r in c.on_depth(Micros(t), Micros(t), &cam.render(&s.scene, &pose, t)) {
                sent.extend(d.push(&r));
            }
        }
        for r in c.poll(Micros(t)) {
            sent.extend(d.push(&r));
            fc.on_bytes(t, &r);
        }
    }
    assert!(sent.iter().any(|f| matches!(f.msg, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))), "it did steer");
    for f in &sent {
        match &f.msg {
            MavMessage::COMMAND_LONG(c) => assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, "{c:?}"),
            MavMessage::COMMAND_INT(c) => panic!("{c:?}"),
            MavMessage::SET_MODE(m) => panic!("{m:?}"),
            MavMessage::HEARTBEAT(h) => assert!(h.base_mode.is_empty()),
            _ => {}
        }
    }
}

/// A whole survey through the binary, recorded, and the recording replayed twice to the same bytes.
#[test]
fn demo_survey_and_a_byte_identical_replay() {
    let _one = crate::support::exclusive();
    let dir = tmp("demo");
    let rec = dir.join("flight");
    // Real time: the real-time link is the point. At twice real time, beside the other tests on a
    // two-core machine, the companion fell behind and fused frames handed over 280 ms late.
    let out = run(&["demo", "--scenario", "single", "--gcs", "none", "--record", rec.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("1 report(s)"), "{text}");
    let (a, b) = (dir.join("replay-a"), dir.join("replay-b"));
    for o in [&a, &b] {
        let r = run(&["replay", rec.to_str().unwrap(), "--out", o.to_str().unwrap()]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stdout));
        assert!(String::from_utf8_lossy(&r.stdout).contains("identical to the recording"));
    }
    for f in ["outbound.tlog", "reports.json"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f}");
    }
    assert_eq!(std::fs::read(a.join("reports.json")).unwrap(), std::fs::read(rec.join("reports.json")).unwrap());
    // A recording is also a dataset: depth and RGB per frame, readable by `talus measure`.
    assert!(rec.join("frames/000000.depth.png").is_file() && rec.join("frames/000000.rgb.png").is_file());
    // Measured offline hover by hover: the frames the flight fused for its report, the same heap.
    let m = run(&["measure", rec.to_str().unwrap(), "--json"]);
    assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
    let v: serde_json::Value = serde_json::from_slice(&m.stdout).unwrap();
    let hovers = v["hovers"].as_array().unwrap();
    assert_eq!(hovers.len(), 1, "{v}");
    let heaps = hovers[0]["report"]["heaps"].as_array().unwrap();
    let truth = talus_sim::scenario::scenario("single", Autopilot::ArduPilot).unwrap().scene.heaps[0].shape.volume_m3();
    let best = heaps
        .iter()
        .map(|h| h["volume_m3"].as_f64().unwrap())
        .min_by(|a, b| (a - truth).abs().total_cmp(&(b - truth).abs()))
        .unwrap();
    eprintln!("offline hover: {best:.3} m3 against {truth:.3}; {} object(s)", heaps.len());
    assert!(((best - truth) / truth).abs() < 0.03, "{best} vs {truth}");
    // The frames the flight fused (`hovers.jsonl`), not the last ones handed over. Not the flight's
    // volume: the recording keeps no masks and no ground, so `talus measure` segments the frames
    // and fits their ground itself (0.06 % from the flight's volume on one run, 2.8 % on another
    // beside a CI run, against the flight's 2.4 % sigma).
    let fused = std::fs::read_to_string(rec.join("hovers.jsonl")).unwrap();
    let fused: serde_json::Value = serde_json::from_str(fused.lines().next().unwrap()).unwrap();
    assert_eq!(hovers[0]["report"]["frames_used"], fused["captured_us"].as_array().unwrap().len(), "{fused}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// pymavlink as an independent ground station on the demo's GCS port: it decodes our HEARTBEAT,
/// STATUSTEXT, NAMED_VALUE_FLOAT and parameter replies, sets a parameter and sends MAV_CMD_USER_1.
#[cfg(feature = "interop")]
#[test]
fn pymavlink_ground_station_sees_the_survey() {
    let _one = crate::support::exclusive();
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    drop(sock);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/data/interop/gcs.py");
    let gcs = std::process::Command::new("python3")
        .args([script, &port.to_string(), "60"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let out = run(&["demo", "--scenario", "single", "--gcs", &format!("127.0.0.1:{port}")]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    let g = gcs.wait_with_output().unwrap();
    assert!(g.status.success(), "pymavlink: {}", String::from_utf8_lossy(&g.stderr));
    let seen: serde_json::Value = serde_json::from_slice(&g.stdout).unwrap();
    eprintln!("pymavlink saw: {seen}");
    // Our heartbeat as pymavlink decodes it: onboard controller, no autopilot, never armed.
    assert_eq!(seen["heartbeat"]["type"], 18);
    assert_eq!(seen["heartbeat"]["autopilot"], 8);
    assert_eq!(seen["heartbeat"]["base_mode"], 0);
    assert_eq!(seen["heartbeat"]["system"], 1);
    assert_eq!(seen["fc_heartbeat"], true);
    let all = talus_fly::params::DEFS.len();
    assert_eq!((seen["params"].as_object().unwrap().len(), seen["param_count"].as_u64()), (all, Some(all as u64)));
    assert!((seen["params"]["TAL_MAX_SPD"].as_f64().unwrap() - 1.2).abs() < 1e-6, "the PARAM_SET took");
    assert!(seen["acks"].as_array().unwrap().iter().any(|a| a[0] == 31010 && a[1] == 0), "USER_1 acknowledged");
    let texts: Vec<&str> = seen["texts"].as_array().unwrap().iter().filter_map(|t| t.as_str()).collect();
    let heap = texts.iter().find(|t| t.starts_with("heap 1: ")).expect("the heap's STATUSTEXT");
    assert!(heap.contains(" m3 +-") && heap.contains(" gravel ") && heap.ends_with(" t"), "with its tonnage: {heap}");
    let named = seen["named"].as_array().unwrap();
    for n in ["HEAP_ID", "HEAP_VOL", "HEAP_SIG"] {
        assert!(named.iter().any(|v| v[0] == n), "{n} in {named:?}");
    }
}

/// `talus fly` as a user runs it: a config file, the simulated FC as a separate process on UDP, the
/// simulated camera rendering from the FC's telemetry, JSON logs, a recording that replays.
#[test]
fn talus_fly_against_talus_sim_fc_in_separate_processes() {
    let _one = crate::support::exclusive();
    let dir = tmp("fly");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    drop(sock);
    let mut fc = crate::support::talus()
        .args(["sim-fc", "--listen", &format!("127.0.0.1:{port}"), "--gcs", "none", "--scenario", "single"])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let config = dir.join("talus.toml");
    std::fs::write(
        &config,
        format!("link = \"udpout:127.0.0.1:{port}\"\nsource = \"sim:single\"\nmaterial = \"gravel\"\n[params]\nTAL_FRAMES = 4\n"),
    )
    .unwrap();
    let rec = dir.join("flight");
    let out = run(&[
        "fly",
        "--config",
        config.to_str().unwrap(),
        "--duration",
        "25",
        "--record",
        rec.to_str().unwrap(),
        "--log-json",
    ]);
    let _ = fc.kill();
    let _ = fc.wait();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("1 heap(s) reported"), "{stdout}\n{stderr}");
    assert!(stderr.lines().all(|l| serde_json::from_str::<serde_json::Value>(l).is_ok()), "JSON log lines: {stderr}");
    assert!(stderr.contains("measuring heap 1 (4 frames)"), "the config's parameter applies: {stderr}");
    let r = run(&["replay", rec.to_str().unwrap()]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stdout));
    // Bad flight arguments: exit 2, one line.
    for (args, msg) in [
        (vec!["fly", "--link", "udp:1.2.3.4:5", "--source", "sim:single"], "expected serial, udpin, udpout or tcpout"),
        (vec!["fly", "--link", "udpin:127.0.0.1:0", "--source", "sim:nowhere"], "no such scenario"),
        (
            vec!["fly", "--link", "udpin:127.0.0.1:0", "--source", "sim:single", "--signing-key", "/nonexistent"],
            "signing key",
        ),
        (vec!["fly", "--source", "sim:single"], "--link is required"),
    ] {
        let o = run(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(msg), "{args:?}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Signed links: a companion with a key logs when the FC's frames stop matching it.
#[test]
fn a_signing_key_mismatch_is_logged() {
    use talus_fly::codec::{Encoder, Signing};
    use talus_fly::companion::Event;
    let cam = talus_sim::camera::sitl_camera();
    let mut c = scenario::sitl_companion(&cam, talus_fly::params::Params::default()).unwrap();
    c.cfg.signing = Some(Signing { key: [1; 32], link_id: 0, accept_unsigned: false });
    let mut c = talus_fly::companion::Companion::new(c.cfg.clone(), c.params.clone());
    let hb = mavlink::dialects::common::MavMessage::HEARTBEAT(mavlink::dialects::common::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mavlink::dialects::common::MavType::MAV_TYPE_QUADROTOR,
        autopilot: mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: mavlink::dialects::common::MavModeFlag::empty(),
        system_status: mavlink::dialects::common::MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    let mut right = Encoder::new(1, 1, Some(Signing { key: [1; 32], link_id: 0, accept_unsigned: false }));
    let mut wrong = Encoder::new(1, 1, Some(Signing { key: [2; 32], link_id: 0, accept_unsigned: false }));
    c.on_bytes(Micros(1_000_000), &right.encode(&hb, talus_sim::scene::EPOCH_US));
    assert_eq!(c.vehicle.system_id, Some(1), "a correctly signed FC is heard");
    for k in 0..5u64 {
        c.on_bytes(Micros(2_000_000 + k * 100_000), &wrong.encode(&hb, talus_sim::scene::EPOCH_US + k));
    }
    let logs: Vec<String> =
        c.take_events().into_iter().filter_map(|e| if let Event::Log(l) = e { Some(l) } else { None }).collect();
    assert!(logs.iter().any(|l| l.contains("key mismatch")), "{logs:?}");
    // Our own frames are signed.
    let out = c.poll(Micros(3_000_000));
    assert!(out.iter().all(|f| f[2] & 1 == 1));
}

/// Nothing beside the flight ends it: a config file that cannot be written (here a path under a file,
/// which not even root can write), a recording whose folder cannot be made, a site log that is a
/// device. Each is a log line and a STATUSTEXT warning; the heap is still measured and reported.
#[test]
fn write_failures_warn_and_the_flight_goes_on() {
    use talus_sim::operator::ParamSet;
    let _one = crate::support::exclusive();
    let dir = tmp("nothing-fatal");
    let file = dir.join("a-file");
    std::fs::write(&file, "not a folder").unwrap();
    let mut s = scenario::scenario("single", Autopilot::ArduPilot).unwrap();
    s.param_set = Some(ParamSet { after_s: 1.0, name: "TAL_MAX_SPD", value: 1.2 });
    let o = scenario::run_with(
        &s,
        |_| {},
        |opts| {
            opts.config_path = Some(file.join("talus.toml"));
            opts.record = Some(file.join("flight"));
            opts.site = Some("/dev/full".into());
        },
    )
    .unwrap();
    assert!(o.passed(), "{:?}", o.violations);
    for want in ["cannot record", "parameter set but not saved", "not filed in the site log"] {
        assert!(o.statustexts.iter().any(|t| t.contains(want)), "{want}: {:?}", o.statustexts);
    }
    for want in ["recording", "parameters not saved", "site log /dev/full"] {
        assert!(o.log.iter().any(|l| l.contains(want)), "{want}: {:?}", o.log);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
