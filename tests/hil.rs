//! The bench-rig kit: every shipped rig file parses, bad ones are refused with the reason, and (feature
//! `interop`, it needs socat) the HIL runner itself runs against the simulated FC behind a pty pair,
//! so the serial path from `talus hil` down to the FC is exercised without hardware.

use std::path::Path;
use talus_fly::link::LinkSpec;
use talus_fly::vehicle::Autopilot;
use talus_sim::hil::Rig;

#[test]
fn shipped_rig_files_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../hil/rigs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let rig = Rig::load(&p).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
            assert!(matches!(rig.link, LinkSpec::Serial { baud: 921_600, .. }), "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 3);
    let ci = Rig::load(&dir.join("ci-pty.toml")).unwrap();
    assert_eq!(ci.autopilot, Autopilot::Px4);
    assert_eq!(ci.fly, ["single"], "one scenario flies over the pty");
    // The ArduPilot bench rig has props off and a real airframe: it may fly nothing.
    let bench = Rig::load(&dir.join("bench-ardupilot.toml")).unwrap();
    assert!(bench.fly.is_empty(), "{:?}", bench.fly);
}

#[test]
fn bad_rig_files_are_refused_with_the_reason() {
    let base = "name = \"r\"\nlink = \"serial:/dev/ttyTHS1:921600\"\nautopilot = \"px4\"\n";
    for (text, want) in [
        (format!("{base}fly = [\"moon\"]\n"), "no scenario \"moon\""),
        (format!("{base}fly = [\"wind\", \"wind\"]\n"), "listed twice"),
        (format!("{base}[[skip]]\nscenario = \"wind\"\nreason = \"indoor bench\"\n"), "skip lists are gone"),
        (base.replace("px4", "inav"), "ardupilot or px4"),
        (base.replace("serial:/dev/ttyTHS1:921600", "serial:/dev/ttyTHS1"), "serial link"),
        (format!("{base}speed = 3\n"), "unknown field"),
        (format!("{base}bench_s = 1\n"), "between 2 and 600"),
    ] {
        let e = Rig::parse(&text, Path::new(".")).unwrap_err();
        assert!(e.contains(want), "{want:?} in {e:?}");
    }
}

#[cfg(feature = "interop")]
#[test]
fn hil_runner_against_the_simulated_fc_over_a_pty_pair() {
    use crate::support::{talus, tmp};
    use std::time::{Duration, Instant};
    let _one = crate::support::exclusive();
    let dir = tmp("hil");
    let (fc_end, our_end) = (dir.join("fc"), dir.join("companion"));
    let mut socat = std::process::Command::new("socat")
        .arg(format!("pty,raw,echo=0,link={}", fc_end.display()))
        .arg(format!("pty,raw,echo=0,link={}", our_end.display()))
        .spawn()
        .expect("socat");
    let t = Instant::now();
    while !(fc_end.exists() && our_end.exists()) && t.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let rigs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../hil/rigs");
    let mut fc = talus()
        .args(["sim-fc", "--autopilot", "px4", "--scenario", "single", "--gcs", "none", "--signing-key"])
        .arg(rigs.join("ci-signing.key"))
        .arg("--listen")
        .arg(format!("serial:{}:921600", fc_end.display()))
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let shipped = std::fs::read_to_string(rigs.join("ci-pty.toml")).unwrap();
    let rig = dir.join("rig.toml");
    let key = rigs.join("ci-signing.key").canonicalize().unwrap();
    let text = shipped
        .replace("/tmp/talus-hil/companion", &our_end.display().to_string())
        .replace("\"ci-signing.key\"", &format!("{:?}", key.display().to_string()));
    std::fs::write(&rig, text).unwrap();
    let out = talus().args(["hil", "--fly", "--rig"]).arg(&rig).output().unwrap();
    let _ = fc.kill();
    let _ = socat.kill();
    let _ = fc.wait();
    let _ = socat.wait();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}");
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for want in [
        "heartbeat                ok",
        "signing                  ok",
        "rate ATTITUDE            ok",
        "param COM_OF_LOSS_T      ok",
        "guidance dry run         ok",
        "scenario single       ok",
        "all checks passed",
    ] {
        assert!(text.contains(want), "{want:?} in\n{text}");
    }
    assert!(text.contains(", 0 sent"), "a dry run sends nothing: {text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_setup_files_are_well_formed() {
    let hil = Path::new(env!("CARGO_MANIFEST_DIR")).join("../hil");
    // The config template loads, and its link is one `talus fly` accepts.
    let (table, params) = talus_fly::config::load_config(&hil.join("talus.toml")).unwrap();
    assert!(LinkSpec::parse(table["link"].as_str().unwrap()).is_ok());
    assert_eq!(params.get("TAL_HEIGHT_M"), 6.0);
    // QGC parameter files: vehicle, component, name, value, MAV_PARAM_TYPE per line.
    for (file, must) in [
        ("params/px4-talus.params", ["COM_OF_LOSS_T", "MAV_1_MODE"]),
        ("params/ardupilot-4.4-4.6-talus.params", ["GUID_TIMEOUT", "SR2_EXTRA1"]),
        ("params/ardupilot-4.7-talus.params", ["GUID_TIMEOUT", "MAV3_EXTRA1"]),
    ] {
        let text = std::fs::read_to_string(hil.join(file)).unwrap();
        let rows: Vec<Vec<&str>> =
            text.lines().filter(|l| !l.starts_with('#') && !l.is_empty()).map(|l| l.split('\t').collect()).collect();
        assert!(
            rows.iter().all(|r| r.len() == 5 && r[3].parse::<f64>().is_ok() && ["2", "4", "6", "9"].contains(&r[4])),
            "{file}"
        );
        for m in must {
            assert!(rows.iter().any(|r| r[2] == m), "{file}: {m}");
        }
        // Each ArduPilot file names its stream rates one way only: 4.7 has no SRn_, 4.4-4.6 no MAVn_
        // (a name the firmware lacks fails to load; that is what the old single file did).
        let names: Vec<&str> = rows.iter().map(|r| r[2]).collect();
        if file.contains("4.7") {
            assert!(names.iter().all(|n| !n.starts_with("SR")), "{file}: {names:?}");
        }
        if file.contains("4.4-4.6") {
            assert!(names.iter().all(|n| !n.starts_with("MAV")), "{file}: {names:?}");
        }
    }
    let actions: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(hil.join("qgc/talus-actions.json")).unwrap()).unwrap();
    let cmds: Vec<(i64, i64)> = actions["actions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| (a["mavCmd"].as_i64().unwrap(), a["compId"].as_i64().unwrap()))
        .collect();
    assert_eq!(cmds, vec![(31010, 191), (31011, 191)]);
    let unit = std::fs::read_to_string(hil.join("systemd/talus.service")).unwrap();
    // The config where the service may write it (parameters from the ground station are saved there).
    assert!(unit.contains("ExecStart=/usr/local/bin/talus fly --config /var/lib/talus/talus.toml"));
    assert!(unit.contains("User=talus") && unit.contains("StateDirectory=talus"));
}

/// `talus hil`'s bench against a simulated ArduCopter 4.7 on UDP: it reads back the parameters the
/// companion relies on, says which stream-rate naming the FC has (so which parameter file loads), and
/// reports a parameter the FC does not have as such.
#[test]
fn the_bench_reads_back_the_fc_parameters_and_their_naming() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    use talus_fly::clock::WallClock;
    use talus_sim::server::{ServerOptions, serve};
    let _one = crate::support::exclusive();
    let s = talus_sim::scenario::scenario("single", Autopilot::ArduPilot).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let mut so = ServerOptions::for_scenario(
        &s,
        LinkSpec::UdpIn("127.0.0.1:0".parse().unwrap()),
        None,
        Arc::new(WallClock::starting_at(0, 1.0)),
        stop.clone(),
        None,
    );
    so.bound = Some(tx);
    so.truth = Arc::new(Mutex::new(Default::default()));
    let server = std::thread::spawn(move || serve(so));
    let addr = rx.recv_timeout(std::time::Duration::from_secs(5)).unwrap();
    let rig = Rig::parse(
        &format!("name = \"udp\"\nlink = \"udpout:{addr}\"\nautopilot = \"ardupilot\"\nbench_s = 4\n"),
        Path::new("."),
    )
    .unwrap();
    let checks = talus_sim::hil::bench(&rig, false, |_| {}).unwrap();
    stop.store(true, Ordering::Relaxed);
    server.join().unwrap().unwrap();
    let get = |n: &str| checks.iter().find(|c| c.name == n).unwrap_or_else(|| panic!("{n}: {checks:?}"));
    for n in ["param GUID_TIMEOUT", "param EK3_SRC1_VELXY", "param RNGFND1_ORIENT", "stream-rate names"] {
        assert!(get(n).ok, "{:?}", get(n));
    }
    assert!(get("stream-rate names").detail.contains("ardupilot-4.7-talus.params"), "{:?}", get("stream-rate names"));
    assert!(get("guidance dry run").detail.contains(", 0 sent"), "{:?}", get("guidance dry run"));
}
