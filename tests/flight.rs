//! The flight side below the SITL: the guidance state machine under a mock clock (every safety rule has
//! a test that fails without it), MAVLink framing, signing, the parameter and command protocols, and
//! the transports (loopback UDP, TCP, a serial pty pair through socat).

use mavlink::Message;
use mavlink::dialects::common::*;
use talus_data::Micros;
use talus_fly::codec::{Decoder, Encoder, Signing, statustext};
use talus_fly::guidance::{Block, Guidance, GuidanceConfig, Inputs, Measured, Phase, Setpoint};
use talus_fly::perception::{Perception, SeenHeap};
use talus_fly::vehicle::{Autopilot, LocalPosition};

const S: u64 = 1_000_000;

/// Everything a setpoint needs, at `t` seconds.
fn ok_inputs(t: f64) -> Inputs {
    Inputs {
        now: Micros((t * 1e6) as u64),
        autopilot: Some(Autopilot::ArduPilot),
        armed: true,
        steering_mode: true,
        link_alive: true,
        survey_enabled: true,
        position: Some(LocalPosition { ned_m: [0.0, 0.0, -6.0], vel_ms: [0.0; 3] }),
        yaw_rad: 0.0,
        range_height_m: Some(6.0),
        state_confirmed: true,
        copter: true,
    }
}

/// A heap `fwd`, `right` metres from the vehicle, seen at `t`.
fn seen(t: f64, fwd: f64, right: f64) -> Perception {
    Perception {
        at: Micros((t * 1e6) as u64),
        heaps: vec![SeenHeap {
            mask_id: 1,
            offset_m: [fwd, right],
            ned_m: Some([fwd, right]),
            footprint_m2: 9.0,
            in_view: true,
            ..SeenHeap::default()
        }],
        height_m: Some(6.0),
        ..Perception::default()
    }
}

/// A guidance centring on a heap 3 m ahead, at t = 1 s.
fn centring() -> Guidance {
    let mut g = Guidance::new(GuidanceConfig::default());
    g.tick(&ok_inputs(0.9));
    g.on_perception(&ok_inputs(1.0), &seen(1.0, 3.0, 0.0));
    assert_eq!(g.phase(), Phase::Centre);
    g
}

fn moving(sp: Option<Setpoint>) -> bool {
    sp.is_some_and(|s| !s.is_zero())
}

#[test]
fn centres_toward_the_heap_within_the_speed_bound() {
    let mut g = centring();
    let sp = g.tick(&ok_inputs(1.1)).setpoint.expect("a setpoint");
    let [f, r, d] = sp.vel_frd_ms;
    assert!(f > 0.0 && r.abs() < 1e-9 && d.abs() < 1e-9, "{sp:?}");
    // Far away: clipped to the speed bound.
    g.on_perception(&ok_inputs(1.2), &seen(1.2, 40.0, 30.0));
    let sp = g.tick(&ok_inputs(1.25)).setpoint.expect("a setpoint");
    let v = sp.vel_frd_ms[0].hypot(sp.vel_frd_ms[1]);
    assert!(v <= GuidanceConfig::default().max_speed_ms + 1e-9 && v > 1.0, "{v}");
}

#[test]
fn every_condition_of_the_gate_stops_setpoints() {
    type Breaker = fn(&mut Inputs);
    let cases: [(&str, Breaker, Block); 7] = [
        ("disarmed", |i| i.armed = false, Block::NotArmed),
        ("not steering mode", |i| i.steering_mode = false, Block::NotSteeringMode),
        ("link down", |i| i.link_alive = false, Block::LinkDown),
        ("no position", |i| i.position = None, Block::NoPosition),
        ("state unconfirmed after an outage", |i| i.state_confirmed = false, Block::AwaitingHeartbeat),
        ("survey off", |i| i.survey_enabled = false, Block::SurveyOff),
        ("not a copter", |i| i.copter = false, Block::NotACopter),
    ];
    for (name, breaker, block) in cases {
        let mut g = centring();
        let mut i = ok_inputs(1.1);
        breaker(&mut i);
        assert_eq!(g.permit(&i), Err(block), "{name}");
        let out = g.tick(&i);
        assert!(!moving(out.setpoint), "{name}: a moving setpoint went out: {:?}", out.setpoint);
        // What is left is a hold where the FC is still ours to hold (no position yet; the survey just
        // stopped: a brake), and silence where it is not (disarmed, another mode, no link).
        if matches!(block, Block::NoPosition | Block::SurveyOff) {
            assert_eq!(out.setpoint, Some(Setpoint::HOLD), "{name}");
        } else {
            assert!(out.setpoint.is_none(), "{name}: {:?}", out.setpoint);
        }
    }
}

#[test]
fn stale_perception_stops_setpoints_and_says_why() {
    let mut g = centring();
    assert!(moving(g.tick(&ok_inputs(1.2)).setpoint));
    // 0.6 s after the last frame: stale (the limit is 0.5 s): hold, not silence (ArduCopter would fly
    // on at the last velocity); said once it lasted a second.
    let out = g.tick(&ok_inputs(1.6));
    assert_eq!(out.setpoint, Some(Setpoint::HOLD));
    assert!(out.texts.is_empty(), "{:?}", out.texts);
    let out = g.tick(&ok_inputs(2.6));
    assert_eq!(out.setpoint, Some(Setpoint::HOLD));
    assert!(out.texts.iter().any(|t| t.contains("no fresh camera frame")), "{:?}", out.texts);
    // A new frame: setpoints resume.
    g.on_perception(&ok_inputs(1.7), &seen(1.7, 2.5, 0.0));
    let out = g.tick(&ok_inputs(1.75));
    assert!(moving(out.setpoint));
    assert!(out.texts.iter().any(|t| t.contains("resumed")));
}

#[test]
fn px4_gets_only_zero_setpoints_before_offboard() {
    let mut g = Guidance::new(GuidanceConfig::default());
    let px4 =
        |t: f64, offboard: bool| Inputs { autopilot: Some(Autopilot::Px4), steering_mode: offboard, ..ok_inputs(t) };
    g.tick(&px4(0.9, false));
    g.on_perception(&px4(1.0, false), &seen(1.0, 3.0, 0.0));
    let sp = g.tick(&px4(1.1, false)).setpoint.expect("PX4 needs the stream before OFFBOARD");
    assert!(sp.is_zero(), "{sp:?}");
    // ArduPilot gets nothing outside GUIDED.
    let mut a = Guidance::new(GuidanceConfig::default());
    let ap = |t: f64| Inputs { steering_mode: false, ..ok_inputs(t) };
    a.tick(&ap(0.9));
    a.on_perception(&ap(1.0), &seen(1.0, 3.0, 0.0));
    assert!(a.tick(&ap(1.1)).setpoint.is_none());
    // In OFFBOARD: steering.
    assert!(moving(g.tick(&px4(1.2, true)).setpoint));
}

#[test]
fn pilot_takeover_stops_setpoints_at_once_and_switches_the_survey_off() {
    let mut g = centring();
    assert!(moving(g.tick(&ok_inputs(1.1)).setpoint));
    let mut i = ok_inputs(1.2);
    i.steering_mode = false;
    let out = g.tick(&i);
    assert!(out.setpoint.is_none(), "the tick that sees the takeover sends nothing");
    assert!(out.disable_survey);
    assert!(out.texts.iter().any(|t| t.contains("pilot took over")));
    assert_eq!(g.phase(), Phase::Off);
    // Back in GUIDED but the survey still off (the pilot must start it again): nothing.
    let mut i = ok_inputs(1.3);
    i.survey_enabled = false;
    assert!(g.tick(&i).setpoint.is_none());
}

#[test]
fn a_mode_change_during_link_loss_pauses_rather_than_stops() {
    let mut g = centring();
    assert!(moving(g.tick(&ok_inputs(1.1)).setpoint));
    let mut down = ok_inputs(1.2);
    down.link_alive = false;
    assert!(g.tick(&down).setpoint.is_none());
    // The link is back, the FC failsafed to another mode meanwhile.
    let mut back = ok_inputs(1.3);
    back.steering_mode = false;
    let out = g.tick(&back);
    assert!(!out.disable_survey, "a failsafe is not a pilot takeover");
    assert!(out.texts.iter().any(|t| t.contains("during link loss")));
    assert!(out.setpoint.is_none());
    // The operator restores the mode: steering resumes with fresh perception.
    g.on_perception(&ok_inputs(1.35), &seen(1.35, 2.0, 0.0));
    assert!(moving(g.tick(&ok_inputs(1.4)).setpoint));
}

#[test]
fn distance_bound_allows_no_outward_motion() {
    let cfg = GuidanceConfig { max_dist_m: 10.0, ..GuidanceConfig::default() };
    let mut g = Guidance::new(cfg);
    g.tick(&ok_inputs(0.9)); // the survey starts at the origin
    let at_edge =
        |t: f64| Inputs { position: Some(LocalPosition { ned_m: [9.5, 0.0, -6.0], vel_ms: [0.0; 3] }), ..ok_inputs(t) };
    // A heap 3 m further out (north) and 2 m to the right of the vehicle, within the bound itself
    // (9.5 + 3 = 12.5 > 10: beyond): skipped.
    let p = Perception {
        at: Micros(S),
        heaps: vec![SeenHeap {
            mask_id: 1,
            offset_m: [3.0, 2.0],
            ned_m: Some([12.5, 2.0]),
            footprint_m2: 4.0,
            in_view: true,
            ..SeenHeap::default()
        }],
        height_m: Some(6.0),
        ..Perception::default()
    };
    g.on_perception(&at_edge(1.0), &p);
    let out = g.tick(&at_edge(1.1));
    assert!(out.texts.iter().any(|t| t.contains("beyond")), "{:?}", out.texts);
    assert!(!moving(out.setpoint));
    // A heap inside the bound but the way there leads outward first: the outward part is removed.
    let mut g = Guidance::new(cfg);
    g.tick(&ok_inputs(0.9));
    let p = Perception {
        at: Micros(S),
        heaps: vec![SeenHeap {
            mask_id: 1,
            offset_m: [0.4, -1.0],
            ned_m: Some([9.9, -1.0]),
            footprint_m2: 4.0,
            in_view: true,
            ..SeenHeap::default()
        }],
        height_m: Some(6.0),
        ..Perception::default()
    };
    g.on_perception(&at_edge(1.0), &p);
    let sp = g.tick(&at_edge(1.1)).setpoint.expect("a setpoint");
    assert!(sp.vel_frd_ms[0] <= 1e-9, "outward (north) velocity at the bound: {sp:?}");
    assert!(sp.vel_frd_ms[1] < 0.0, "sideways motion stays: {sp:?}");
}

#[test]
fn a_lost_heap_holds_then_gives_up() {
    let mut g = centring();
    let empty = |t: f64| Perception {
        at: Micros((t * 1e6) as u64),
        heaps: vec![],
        height_m: Some(6.0),
        ..Perception::default()
    };
    for k in 0..8 {
        let t = 1.2 + 0.2 * f64::from(k);
        g.on_perception(&ok_inputs(t), &empty(t));
    }
    assert_eq!(g.phase(), Phase::Lost);
    let sp = g.tick(&ok_inputs(2.7)).setpoint.expect("holding");
    assert!(sp.vel_frd_ms[0] == 0.0 && sp.vel_frd_ms[1] == 0.0, "holds position: {sp:?}");
    let mut gave_up = false;
    for k in 0..30 {
        let t = 2.8 + 0.2 * f64::from(k);
        gave_up |= g.on_perception(&ok_inputs(t), &empty(t)).texts.iter().any(|t| t.contains("giving up"));
    }
    assert!(gave_up);
    assert_eq!(g.phase(), Phase::Wait);
}

#[test]
fn holds_height_from_the_camera_ground_plane_within_the_vertical_bound() {
    let mut g = Guidance::new(GuidanceConfig::default());
    g.tick(&ok_inputs(0.9));
    let mut p = seen(1.0, 0.05, 0.0);
    p.height_m = Some(9.0);
    g.on_perception(&ok_inputs(1.0), &p);
    let sp = g.tick(&ok_inputs(1.05)).setpoint.expect("a setpoint");
    // 3 m too high: descend (down is positive), no faster than the bound.
    assert!((sp.vel_frd_ms[2] - GuidanceConfig::default().max_vz_ms).abs() < 1e-9, "{sp:?}");
    // The rangefinder (here 4 m) gives the height above what is below when the camera has no ground.
    let mut p = seen(1.1, 0.05, 0.0);
    p.height_m = None;
    g.on_perception(&ok_inputs(1.1), &p);
    let mut i = ok_inputs(1.15);
    i.range_height_m = Some(4.0);
    let sp = g.tick(&i).setpoint.expect("a setpoint");
    assert!(sp.vel_frd_ms[2] < 0.0, "climbs from 4 m: {sp:?}");
}

#[test]
fn measures_only_when_centred_steady_and_wholly_in_view() {
    let mut g = Guidance::new(GuidanceConfig { frames: 3, ..GuidanceConfig::default() });
    g.tick(&ok_inputs(0.9));
    // Centred but cut by the image border: no collection.
    let mut p = seen(1.0, 0.1, 0.0);
    p.heaps[0].in_view = false;
    g.on_perception(&ok_inputs(1.0), &p);
    let o = g.on_perception(&ok_inputs(1.2), &p);
    assert!(o.collect.is_none());
    // Wholly in view and steady: three frames, then ready.
    let mut n = 0;
    for k in 0..3 {
        let t = 1.4 + 0.2 * f64::from(k);
        n += usize::from(g.on_perception(&ok_inputs(t), &seen(t, 0.1, 0.0)).collect.is_some());
    }
    assert_eq!(n, 3);
    assert!(g.ready_to_measure());
    let sand = talus_measure::measure::Density::of(talus_core::Material::MasonSand);
    let measured = Measured {
        kind: talus_core::ObjectKind::Heap,
        volume_m3: 12.41,
        sigma_m3: 0.22,
        material: "sand",
        tonnage: Some(sand.tonnage(12.41, 0.22)),
    };
    let (out, rep) = g.on_measured(Micros(2 * S), &measured);
    // The tonnage with the material's density (1.55 t/m3): 19.2 t.
    assert_eq!(out.texts, vec!["heap 1: 12.41 m3 +-0.22 sand 19.2 t".to_string()]);
    let rep = rep.expect("a report");
    assert!((rep.mass_t.unwrap() - 19.2355).abs() < 1e-6);
    // 10 % of the density and the volume's sigma: 1.96 t.
    assert!((rep.mass_sigma_t.unwrap() - (1.55f64 * 0.22).hypot(1.92355)).abs() < 1e-4);
    assert!(
        talus_fly::guidance::report_line(&rep).ends_with("sand 19.2 t +- 2.0"),
        "{}",
        talus_fly::guidance::report_line(&rep)
    );
    // No material: no trailing blank, no tonnage.
    let plain =
        talus_fly::guidance::Report { material: String::new(), mass_t: None, mass_sigma_t: None, ..rep.clone() };
    assert_eq!(talus_fly::guidance::report_line(&plain), "heap 1: 12.410 m3 +- 0.220");
    // And the STATUSTEXT without a material ends in the sigma, not a blank.
    let mut h = Guidance::new(GuidanceConfig { frames: 1, ..GuidanceConfig::default() });
    h.tick(&ok_inputs(0.9));
    h.on_perception(&ok_inputs(1.0), &seen(1.0, 0.1, 0.0));
    h.on_perception(&ok_inputs(1.2), &seen(1.2, 0.1, 0.0));
    let bare = Measured { material: "", tonnage: None, ..measured };
    assert_eq!(h.on_measured(Micros(2 * S), &bare).0.texts, vec!["heap 1: 12.41 m3 +-0.22".to_string()]);
    // The same heap again: never re-measured.
    g.on_perception(&ok_inputs(2.2), &seen(2.2, 0.1, 0.0));
    assert_ne!(g.phase(), Phase::Centre);
    // Moving: a measurement in progress is thrown away.
    let mut g = Guidance::new(GuidanceConfig { frames: 3, ..GuidanceConfig::default() });
    g.tick(&ok_inputs(0.9));
    g.on_perception(&ok_inputs(1.0), &seen(1.0, 0.1, 0.0));
    g.on_perception(&ok_inputs(1.2), &seen(1.2, 0.1, 0.0));
    let mut fast = ok_inputs(1.4);
    fast.position = Some(LocalPosition { ned_m: [0.0; 3], vel_ms: [1.0, 0.0, 0.0] });
    assert!(g.on_perception(&fast, &seen(1.4, 0.1, 0.0)).discard);
}

// ----- MAVLink framing and signing -----

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 4,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

#[test]
fn decoder_skips_garbage_and_reads_v1_and_v2() {
    let mut enc = Encoder::new(1, 1, None);
    let v2 = enc.encode(&heartbeat(), 0);
    let mut v1 = mavlink::MAVLinkV1MessageRaw::new();
    v1.serialize_message(mavlink::MavHeader { system_id: 1, component_id: 1, sequence: 9 }, &heartbeat());
    let mut stream = b"\x00\xFDgarbage\xFE\x03noise".to_vec();
    stream.extend(&v2);
    stream.extend(b"\xFD\xFD\xFD");
    stream.extend(v1.raw_bytes());
    let mut d = Decoder::new(None);
    // Fed one byte at a time: frames split anywhere still come out whole.
    let frames: Vec<_> = stream.iter().flat_map(|b| d.push(std::slice::from_ref(b))).collect();
    assert_eq!(frames.len(), 2, "{:?}", d.stats);
    assert_eq!(frames[0].version, mavlink::MavlinkVersion::V2);
    assert_eq!(frames[1].version, mavlink::MavlinkVersion::V1);
    assert_eq!(frames[1].sequence, 9);
    assert!(d.stats.garbage_bytes > 10);
}

#[test]
fn unknown_enum_values_and_message_ids_are_dropped_and_counted() {
    let mut enc = Encoder::new(1, 1, None);
    let mut bad_enum = enc.encode(&heartbeat(), 0);
    // HEARTBEAT payload byte 4 is `type`: 200 is no MAV_TYPE. Re-seal the CRC so only the enum is wrong.
    bad_enum[10 + 4] = 200;
    let n = bad_enum.len();
    let crc = mavlink::calculate_crc(&bad_enum[1..n - 2], MavMessage::extra_crc(0));
    bad_enum[n - 2..].copy_from_slice(&crc.to_le_bytes());
    // A well-framed message id no dialect here knows.
    let mut unknown = vec![0xFD, 2, 0, 0, 7, 1, 1, 0x10, 0x27, 0x00, 0xAA, 0xBB];
    unknown.extend([0x12, 0x34]);
    let mut d = Decoder::new(None);
    let mut stream = bad_enum.clone();
    stream.extend(&unknown);
    stream.extend(enc.encode(&heartbeat(), 0));
    let frames = d.push(&stream);
    assert_eq!(frames.len(), 1, "the good frame after them still decodes");
    assert_eq!(d.stats.undecodable, 2, "{:?}", d.stats);
}

#[test]
fn signing_accepts_our_key_and_rejects_others_and_replays() {
    let key = [7u8; 32];
    let sign = |k: [u8; 32], accept_unsigned| Some(Signing { key: k, link_id: 1, accept_unsigned });
    let mut enc = Encoder::new(1, 191, sign(key, false));
    let a = enc.encode(&heartbeat(), 1_767_225_600_000_000);
    let b = enc.encode(&heartbeat(), 1_767_225_600_000_000);
    assert_eq!(a[2] & 1, 1, "signed flag");
    let mut good = Decoder::new(sign(key, false));
    assert_eq!(good.push(&a).len(), 1);
    assert!(good.push(&a).is_empty(), "a replayed frame (same timestamp) is refused");
    assert_eq!(good.push(&b).len(), 1, "timestamps rise within one 10 us tick");
    assert_eq!(good.stats.bad_signature, 1);
    let mut wrong = Decoder::new(sign([8u8; 32], false));
    assert!(wrong.push(&a).is_empty());
    assert_eq!(wrong.stats.bad_signature, 1);
    // Unsigned traffic: dropped unless allowed.
    let unsigned = Encoder::new(1, 1, None).encode(&heartbeat(), 0);
    let mut strict = Decoder::new(sign(key, false));
    assert!(strict.push(&unsigned).is_empty());
    assert_eq!(strict.stats.unsigned_dropped, 1);
    let mut lenient = Decoder::new(sign(key, true));
    assert_eq!(lenient.push(&unsigned).len(), 1);
    // Key files: 32 raw bytes or 64 hex digits.
    assert_eq!(Signing::key_from_file_bytes(&[7u8; 32]).unwrap(), key);
    assert_eq!(Signing::key_from_file_bytes("07".repeat(32).as_bytes()).unwrap(), key);
    assert!(Signing::key_from_file_bytes(b"short").is_err());
}

#[test]
fn statustext_fits_or_is_chunked() {
    let one = statustext(MavSeverity::MAV_SEVERITY_INFO, "heap 2: 12.41 m3 +-0.22 sand", 5);
    assert_eq!(one.len(), 1);
    let long = "x".repeat(120);
    let chunks = statustext(MavSeverity::MAV_SEVERITY_INFO, &long, 5);
    assert_eq!(chunks.len(), 3);
    let mut text = String::new();
    for (k, c) in chunks.iter().enumerate() {
        let MavMessage::STATUSTEXT(s) = c else { panic!("{c:?}") };
        assert_eq!((s.id, s.chunk_seq as usize), (5, k));
        text.extend(s.text.iter().take_while(|&&b| b != 0).map(|&b| b as char));
    }
    assert_eq!(text, long);
    // Exactly 100 characters: two full chunks and an empty one that ends the text.
    assert_eq!(statustext(MavSeverity::MAV_SEVERITY_INFO, &"y".repeat(100), 6).len(), 3);
}

// ----- parameters, commands, identity: the companion object -----

use talus_fly::companion::{COMPONENT_ID, Companion, CompanionConfig};
use talus_fly::params::{DEFS, Params};

fn companion() -> Companion {
    let k = talus_core::Intrinsics::new(424, 240, 231.0, 231.0, 211.5, 119.5).unwrap();
    Companion::new(
        CompanionConfig {
            camera: k,
            measure: talus_core::MeasureConfig::default(),
            material: None,
            default_system_id: 1,
            signing: None,
            signing_state: None,
        },
        Params::default(),
    )
}

/// A signed MAV_CMD_USER_1 recorded off the air cannot start a survey again after the companion
/// restarts: with signing's stored memory it is an old timestamp of a known stream; without it (a
/// lost card) it is more than a minute behind the companion's clock. A fresh command still works.
#[test]
fn a_recorded_signed_command_is_refused_after_a_restart() {
    use talus_fly::codec::{SigningState, command_long};
    let key = [7u8; 32];
    let ours = Signing { key, link_id: 0, accept_unsigned: false };
    let signed = |state: Option<SigningState>| {
        let mut c = companion();
        c.cfg.signing = Some(ours.clone());
        c.cfg.signing_state = state;
        Companion::new(c.cfg.clone(), c.params.clone())
    };
    let mut gcs = Encoder::new(255, 190, Some(Signing { link_id: 1, ..ours.clone() }));
    let t1 = 1_800_000_000_000_000u64; // 2027
    let user1 = gcs.encode(&command_long(MavCmd::MAV_CMD_USER_1, [0.0; 2], 1, COMPONENT_ID, 0), t1);
    let mut c = signed(None);
    c.on_bytes(Micros(t1), &user1);
    assert!(c.params.survey_enabled(), "the live command is accepted");
    let state = c.signing_state();
    // Restarted 20 s later with the stored state: the replay is refused.
    let mut c2 = signed(Some(state));
    c2.on_bytes(Micros(t1 + 20 * S), &user1);
    assert!(!c2.params.survey_enabled(), "a replay after a restart must not start the survey");
    assert_eq!(c2.decode_stats().bad_signature, 1);
    // Restarted without its memory two minutes later: refused by the one-minute window.
    let mut c3 = signed(None);
    c3.on_bytes(Micros(t1 + 120 * S), &user1);
    assert!(!c3.params.survey_enabled());
    // A fresh command from the ground station works.
    let fresh = gcs.encode(&command_long(MavCmd::MAV_CMD_USER_1, [0.0; 2], 1, COMPONENT_ID, 0), t1 + 121 * S);
    c3.on_bytes(Micros(t1 + 121 * S), &fresh);
    assert!(c3.params.survey_enabled());
}

/// Messages in a batch of frames.
fn decode(frames: &[Vec<u8>]) -> Vec<MavMessage> {
    let mut d = Decoder::new(None);
    frames.iter().flat_map(|f| d.push(f)).map(|f| f.msg).collect()
}

fn gcs(msg: &MavMessage) -> Vec<u8> {
    Encoder::new(255, 190, None).encode(msg, 0)
}

fn id(s: &str) -> mavlink::types::CharArray<16> {
    s.into()
}

#[test]
fn heartbeat_is_an_onboard_controller_that_is_never_armed() {
    let mut c = companion();
    let out = decode(&c.poll(Micros(S)));
    let hb = out.iter().find_map(|m| if let MavMessage::HEARTBEAT(h) = m { Some(h) } else { None }).unwrap();
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
    assert!(hb.base_mode.is_empty(), "{:?}", hb.base_mode);
    // No camera frame yet: it cannot see.
    assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
}

#[test]
fn parameter_protocol_list_read_set_and_refuse() {
    let mut c = companion();
    let list =
        MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: COMPONENT_ID });
    let values = decode(&c.on_bytes(Micros(S), &gcs(&list)));
    assert_eq!(values.len(), DEFS.len());
    for (i, v) in values.iter().enumerate() {
        let MavMessage::PARAM_VALUE(p) = v else { panic!("{v:?}") };
        assert_eq!((p.param_index as usize, p.param_count as usize), (i, DEFS.len()));
    }
    let read = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 0,
        param_id: id("TAL_HEIGHT_M"),
    });
    let r = decode(&c.on_bytes(Micros(S), &gcs(&read)));
    assert!(matches!(&r[..], [MavMessage::PARAM_VALUE(p)] if p.param_value == 6.0));
    let set = |v: f32| {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: COMPONENT_ID,
            param_id: id("TAL_MAX_SPD"),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    };
    let r = decode(&c.on_bytes(Micros(S), &gcs(&set(1.2))));
    assert!(matches!(&r[..], [MavMessage::PARAM_VALUE(p)] if p.param_value == 1.2));
    assert!(c.take_params_changed());
    assert_eq!(c.guidance.cfg.max_speed_ms, f64::from(1.2f32), "applied to guidance at once");
    // Out of range: refused, and the current value echoed so the GCS shows the truth.
    let r = decode(&c.on_bytes(Micros(S), &gcs(&set(50.0))));
    assert!(matches!(&r[..], [MavMessage::PARAM_VALUE(p)] if p.param_value == 1.2));
    assert!(!c.take_params_changed());
    // Addressed to another component: not ours to answer.
    let other = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 });
    assert!(c.on_bytes(Micros(S), &gcs(&other)).is_empty());
}

#[test]
fn params_persist_to_the_config_file_and_survey_enable_never_does() {
    let dir = std::env::temp_dir().join(format!("talus-params-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("talus.toml");
    std::fs::write(&path, "link = \"udpin:0.0.0.0:14540\"\n[params]\nTAL_HEIGHT_M = 8.0\n").unwrap();
    let (table, mut p) = talus_fly::config::load_config(&path).unwrap();
    assert_eq!(p.get("TAL_HEIGHT_M"), 8.0);
    assert_eq!(table["link"].as_str(), Some("udpin:0.0.0.0:14540"));
    p.set("TAL_FRAMES", 7.0).unwrap();
    p.set("TAL_SURVEY_EN", 1.0).unwrap();
    talus_fly::config::save_params(&path, &p).unwrap();
    let (table, q) = talus_fly::config::load_config(&path).unwrap();
    assert_eq!((q.get("TAL_FRAMES"), q.get("TAL_HEIGHT_M"), q.get("TAL_SURVEY_EN")), (7.0, 8.0, 0.0));
    assert_eq!(table["link"].as_str(), Some("udpin:0.0.0.0:14540"), "other keys kept");
    std::fs::write(&path, "[params]\nTAL_SURVEY_EN = 1\n").unwrap();
    assert!(talus_fly::config::load_config(&path).is_err());
    std::fs::write(&path, "[params]\nTAL_HEIGHT_M = 500\n").unwrap();
    assert!(talus_fly::config::load_config(&path).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn user_1_starts_user_2_stops_others_unsupported() {
    let mut c = companion();
    let cmd = |command, comp| talus_fly::codec::command_long(command, [0.0; 2], 1, comp, 0);
    let ack_of = |msgs: &[MavMessage]| {
        msgs.iter().find_map(|m| {
            if let MavMessage::COMMAND_ACK(a) = m { Some((a.command, a.result, a.target_system)) } else { None }
        })
    };
    let r = decode(&c.on_bytes(Micros(S), &gcs(&cmd(MavCmd::MAV_CMD_USER_1, COMPONENT_ID))));
    assert_eq!(ack_of(&r), Some((MavCmd::MAV_CMD_USER_1, MavResult::MAV_RESULT_ACCEPTED, 255)));
    assert!(c.params.survey_enabled());
    assert!(r.iter().any(|m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_value == 1.0)));
    let r = decode(&c.on_bytes(Micros(S), &gcs(&cmd(MavCmd::MAV_CMD_USER_2, COMPONENT_ID))));
    assert_eq!(ack_of(&r).map(|a| a.1), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(!c.params.survey_enabled());
    let r = decode(&c.on_bytes(Micros(S), &gcs(&cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, COMPONENT_ID))));
    assert_eq!(ack_of(&r).map(|a| a.1), Some(MavResult::MAV_RESULT_UNSUPPORTED));
    // A command for the autopilot is not ours.
    assert!(c.on_bytes(Micros(S), &gcs(&cmd(MavCmd::MAV_CMD_USER_1, 1))).is_empty());
}

/// The simulated FC and the companion wired back to back (no camera), for `secs` seconds.
fn back_to_back(
    fc: &mut talus_sim::fc::SimFc,
    c: &mut Companion,
    from_s: f64,
    secs: f64,
    mut each: impl FnMut(u64, &mut talus_sim::fc::SimFc),
) {
    let t0 = (from_s * 1e6) as u64;
    let mut t = t0;
    while t < t0 + (secs * 1e6) as u64 {
        t += 10_000;
        each(t, fc);
        fc.step(t);
        let mut to_c = fc.poll(t);
        let mut to_fc = Vec::new();
        while !to_c.is_empty() || !to_fc.is_empty() {
            for p in std::mem::take(&mut to_c) {
                to_fc.extend(c.on_bytes(Micros(t), &p));
            }
            for r in std::mem::take(&mut to_fc) {
                to_c.extend(fc.on_bytes(t, &r));
            }
        }
        for r in c.poll(Micros(t)) {
            to_c.extend(fc.on_bytes(t, &r));
        }
        for p in to_c {
            c.on_bytes(Micros(t), &p);
        }
    }
}

#[test]
fn learns_the_fc_requests_rates_and_asks_again_after_a_reboot() {
    use talus_fly::vehicle::Autopilot;
    use talus_sim::fc::{SimFc, SimFcConfig};
    let mut cfg = SimFcConfig::new(Autopilot::Px4);
    cfg.system_id = 42;
    let mut fc = SimFc::new(cfg, Box::new(|_, _| 0.0));
    fc.place(0, [0.0, 0.0, -5.0]);
    let mut c = companion();
    back_to_back(&mut fc, &mut c, 0.0, 3.0, |_, _| {});
    assert_eq!(c.vehicle.system_id, Some(42));
    assert_eq!(c.vehicle.autopilot, Some(Autopilot::Px4));
    assert!(c.vehicle.attitude.is_some(), "attitude");
    assert!(c.vehicle.position.is_some(), "position");
    assert!(c.vehicle.range_m.is_some(), "range");
    let log: Vec<String> = c.take_events().iter().map(|e| format!("{e:?}")).collect();
    assert_eq!(log.iter().filter(|l| l.contains("accepted message")).count(), 3, "{log:?}");
    // Reboot: streams stop; the companion notices and asks again.
    back_to_back(&mut fc, &mut c, 3.0, 8.0, |t, fc| {
        if t == 3_500_000 {
            fc.reboot(t);
        }
    });
    assert!(c.vehicle.attitude.is_some_and(|a| a.fresh(Micros(11_000_000), 200_000)), "attitude streams again");
    let log: Vec<String> = c.take_events().iter().map(|e| format!("{e:?}")).collect();
    assert!(log.iter().any(|l| l.contains("requesting message rates again")), "{log:?}");
}

// ----- transports -----

use std::time::{Duration, Instant};
use talus_fly::link::{Link, LinkSpec};

/// Polls `link` until `want` bytes arrived (or 3 s).
fn read_n(link: &mut Link, want: usize) -> Vec<u8> {
    let t = Instant::now();
    let mut got = Vec::new();
    while got.len() < want && t.elapsed() < Duration::from_secs(3) {
        got.extend(link.recv());
        std::thread::sleep(Duration::from_millis(2));
    }
    got
}

#[test]
fn link_specs_parse_and_refuse() {
    assert_eq!(
        LinkSpec::parse("serial:/dev/ttyTHS1:921600"),
        Ok(LinkSpec::Serial { path: "/dev/ttyTHS1".into(), baud: 921_600 })
    );
    assert!(matches!(LinkSpec::parse("udpin:0.0.0.0:14540"), Ok(LinkSpec::UdpIn(_))));
    assert!(matches!(LinkSpec::parse("tcpout:127.0.0.1:5760"), Ok(LinkSpec::TcpOut(_))));
    for bad in ["serial:/dev/ttyS0", "udp:1.2.3.4:5", "udpin:nowhere", "serial:/dev/x:fast"] {
        assert!(LinkSpec::parse(bad).is_err(), "{bad}");
    }
}

#[test]
fn udp_loopback_both_ways_and_a_restarted_peer_is_followed() {
    let mut server = Link::open(LinkSpec::UdpIn("127.0.0.1:0".parse().unwrap()));
    let addr = server.local_addr().unwrap();
    let frame = Encoder::new(1, 1, None).encode(&heartbeat(), 0);
    // udpin says nothing before a peer spoke.
    server.send(&frame);
    let mut client = Link::open(LinkSpec::UdpOut(addr));
    client.send(&frame);
    assert_eq!(read_n(&mut server, frame.len()), frame);
    server.send(&frame);
    assert_eq!(read_n(&mut client, frame.len()), frame);
    // The peer restarts on another port: the server answers the new one.
    drop(client);
    let mut client2 = Link::open(LinkSpec::UdpOut(addr));
    client2.send(&frame);
    assert_eq!(read_n(&mut server, frame.len()), frame);
    server.send(&frame);
    assert_eq!(read_n(&mut client2, frame.len()), frame);
    assert!(server.take_log().iter().filter(|l| l.contains("peer")).count() >= 2);
}

#[test]
fn tcp_reconnects_after_the_peer_goes_away() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let mut link = Link::open(LinkSpec::TcpOut(addr));
    assert!(link.is_open());
    let frame = Encoder::new(1, 1, None).encode(&heartbeat(), 0);
    {
        let (mut s, _) = listener.accept().unwrap();
        std::io::Write::write_all(&mut s, &frame).unwrap();
        assert_eq!(read_n(&mut link, frame.len()), frame);
    } // the peer closes
    let t = Instant::now();
    while link.is_open() && t.elapsed() < Duration::from_secs(3) {
        link.recv();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(!link.is_open(), "a closed peer is noticed");
    listener.set_nonblocking(true).unwrap();
    let t = Instant::now();
    let mut accepted = None;
    while accepted.is_none() && t.elapsed() < Duration::from_secs(5) {
        link.recv();
        accepted = listener.accept().ok();
        std::thread::sleep(Duration::from_millis(10));
    }
    let (mut s, _) = accepted.expect("the link reconnected");
    s.set_nonblocking(false).unwrap();
    std::io::Write::write_all(&mut s, &frame).unwrap();
    assert_eq!(read_n(&mut link, frame.len()), frame);
    assert_eq!(link.reopened, 1);
}

/// A pty pair from socat (CI installs it): the serial path end to end, and a device that disappears
/// and comes back.
#[cfg(feature = "interop")]
#[test]
fn serial_over_a_pty_pair_survives_the_device_going_away() {
    let dir = std::env::temp_dir().join(format!("talus-pty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (a, b) = (dir.join("fc"), dir.join("companion"));
    let socat = |a: &std::path::Path, b: &std::path::Path| {
        let child = std::process::Command::new("socat")
            .arg(format!("pty,raw,echo=0,link={}", a.display()))
            .arg(format!("pty,raw,echo=0,link={}", b.display()))
            .spawn()
            .expect("socat (apt-get install socat)");
        let t = Instant::now();
        while !(a.exists() && b.exists()) && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        child
    };
    let mut s1 = socat(&a, &b);
    let mut link = Link::open(LinkSpec::Serial { path: b.display().to_string(), baud: 921_600 });
    assert!(link.is_open(), "{:?}", link.take_log());
    let frame = Encoder::new(1, 1, None).encode(&heartbeat(), 0);
    let mut fc = std::fs::OpenOptions::new().read(true).write(true).open(&a).unwrap();
    std::io::Write::write_all(&mut fc, &frame).unwrap();
    let got = read_n(&mut link, frame.len());
    let mut d = Decoder::new(None);
    assert_eq!(d.push(&got).len(), 1);
    link.send(&frame);
    let mut back = vec![0u8; frame.len()];
    std::io::Read::read_exact(&mut fc, &mut back).unwrap();
    assert_eq!(back, frame);
    // Unplugged: socat goes, the ptys vanish.
    drop(fc);
    s1.kill().unwrap();
    s1.wait().unwrap();
    let t = Instant::now();
    while link.is_open() && t.elapsed() < Duration::from_secs(5) {
        link.recv();
        link.send(&frame);
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!link.is_open(), "the lost device is noticed");
    // Plugged back in: reopened with back-off.
    let _ = std::fs::remove_file(&a);
    let _ = std::fs::remove_file(&b);
    let mut s2 = socat(&a, &b);
    let t = Instant::now();
    while !link.is_open() && t.elapsed() < Duration::from_secs(10) {
        link.recv();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(link.is_open(), "{:?}", link.take_log());
    let mut fc = std::fs::OpenOptions::new().read(true).write(true).open(&a).unwrap();
    std::io::Write::write_all(&mut fc, &frame).unwrap();
    let got = read_n(&mut link, frame.len());
    assert_eq!(Decoder::new(None).push(&got).len(), 1);
    s2.kill().unwrap();
    let _ = s2.wait();
    let _ = std::fs::remove_dir_all(&dir);
}

/// Clearance: a pile in view whose top stands 5 m above the ground needs the camera at 7 m (2 m clear,
/// TAL_MIN_CLEAR): from 6 m guidance climbs, and moves no closer over it until high enough.
#[test]
fn climbs_to_clear_the_highest_surface_in_view_before_moving_over_it() {
    let mut g = centring();
    let mut p = seen(1.1, 3.0, 0.0);
    p.top_m = Some(5.0);
    p.heaps[0].top_m = 5.0;
    g.on_perception(&ok_inputs(1.1), &p);
    let sp = g.tick(&ok_inputs(1.15)).setpoint.expect("a setpoint");
    assert!(sp.vel_frd_ms[2] < -0.5, "climbs (down is positive): {sp:?}");
    assert!(sp.vel_frd_ms[0].abs() < 1e-9 && sp.vel_frd_ms[1].abs() < 1e-9, "no move while 1 m too low: {sp:?}");
    // High enough (6.9 m): it moves on.
    p.height_m = Some(6.9);
    p.at = Micros(1_200_000);
    g.on_perception(&ok_inputs(1.2), &p);
    let sp = g.tick(&ok_inputs(1.25)).setpoint.expect("a setpoint");
    assert!(sp.vel_frd_ms[0] > 0.5, "moves toward the heap: {sp:?}");
    // The rangefinder sees something 1.5 m below (closer than the clearance): climb whatever the camera says.
    let mut i = ok_inputs(1.3);
    i.range_height_m = Some(1.5);
    p.below_m = Some(1.5);
    g.on_perception(&i, &p);
    assert!(g.tick(&i).setpoint.expect("a setpoint").vel_frd_ms[2] < 0.0);
}

/// A pile whose top plus the clearance lies above TAL_MAX_ALT is skipped with a message.
#[test]
fn a_pile_that_needs_more_than_the_altitude_bound_is_skipped() {
    let mut g = Guidance::new(GuidanceConfig { max_alt_m: 8.0, ..GuidanceConfig::default() });
    g.tick(&ok_inputs(0.9));
    let mut p = seen(1.0, 3.0, 0.0);
    p.heaps[0].top_m = 6.5;
    p.top_m = Some(6.5);
    g.on_perception(&ok_inputs(1.0), &p);
    let out = g.tick(&ok_inputs(1.05));
    assert!(out.texts.iter().any(|t| t.contains("TAL_MAX_ALT") && t.contains("skipped")), "{:?}", out.texts);
    assert!(!moving(out.setpoint) || out.setpoint.is_some_and(|s| s.vel_frd_ms[0] == 0.0), "{:?}", out.setpoint);
}

/// The camera says 6 m down, the rangefinder 3 m: one of them is wrong; hold and say so.
#[test]
fn camera_and_rangefinder_that_disagree_hold_the_vehicle() {
    let mut g = centring();
    let mut p = seen(1.1, 3.0, 0.0);
    p.below_m = Some(6.0);
    p.below_sigma_m = 0.02;
    g.on_perception(&ok_inputs(1.1), &p);
    let mut i = ok_inputs(1.15);
    i.range_height_m = Some(3.0);
    assert_eq!(g.permit(&i), Err(Block::SensorsDisagree));
    assert_eq!(g.tick(&i).setpoint, Some(Setpoint::HOLD));
    let mut texts = Vec::new();
    for k in 0..12 {
        let t = 1.2 + 0.1 * f64::from(k);
        p.at = Micros((t * 1e6) as u64);
        let mut i = ok_inputs(t);
        i.range_height_m = Some(3.0);
        g.on_perception(&i, &p);
        texts.extend(g.tick(&i).texts);
    }
    assert!(texts.iter().any(|t| t.contains("camera and rangefinder disagree")), "{texts:?}");
    // Agreeing again (6.1 m), setpoints move again.
    let mut i = ok_inputs(2.5);
    i.range_height_m = Some(6.1);
    p.at = i.now;
    g.on_perception(&i, &p);
    assert!(moving(g.tick(&i).setpoint));
}

/// Centring has a time bound (TAL_CENTRE_S): a heap not measured by then is given up, with a message.
#[test]
fn centring_gives_up_after_its_time_bound() {
    let mut g = Guidance::new(GuidanceConfig { centre_timeout_s: 10.0, ..GuidanceConfig::default() });
    g.tick(&ok_inputs(0.9));
    let mut texts = Vec::new();
    for k in 0..120 {
        let t = 1.0 + 0.1 * f64::from(k);
        // Seen, but never steady (always 3 m off: the vehicle does not move in this test).
        g.on_perception(&ok_inputs(t), &seen(t, 3.0, 0.0));
        texts.extend(g.tick(&ok_inputs(t + 0.05)).texts);
    }
    assert!(texts.iter().any(|t| t.contains("not measured within 10 s")), "{texts:?}");
    assert_ne!(g.phase(), Phase::Measure);
}

/// A heap larger than the view: centred but cut by the border, guidance climbs to fit it, and at
/// TAL_MAX_ALT gives up on it with a message.
#[test]
fn a_heap_larger_than_the_view_is_climbed_over_then_given_up_at_the_bound() {
    let mut g = Guidance::new(GuidanceConfig { max_alt_m: 9.0, ..GuidanceConfig::default() });
    g.tick(&ok_inputs(0.9));
    let mut texts = Vec::new();
    let (mut h, mut highest) = (6.0, 0.0f64);
    for k in 0..200 {
        let t = 1.0 + 0.1 * f64::from(k);
        let mut p = seen(t, 0.05, 0.0);
        p.heaps[0].in_view = false;
        p.height_m = Some(h);
        texts.extend(g.on_perception(&ok_inputs(t), &p).texts);
        let out = g.tick(&ok_inputs(t + 0.05));
        // The vehicle follows the vertical command.
        h -= out.setpoint.map_or(0.0, |s| s.vel_frd_ms[2]) * 0.1;
        highest = highest.max(h);
        texts.extend(out.texts);
    }
    assert!(texts.iter().any(|t| t.contains("larger than the view")), "{texts:?}");
    assert!(highest > 8.5, "climbed toward the bound: {highest}");
    assert!(texts.iter().any(|t| t.contains("does not fit in view")), "{texts:?}");
}

/// `udpin` is open to anyone: the companion's link locks to the peer that speaks as a flight
/// controller (a HEARTBEAT from an autopilot) and ignores every other sender, also one that then sends
/// an FC's heartbeat of its own while the FC is alive.
#[test]
fn udpin_locks_to_the_flight_controller_and_ignores_stray_senders() {
    use std::net::UdpSocket;
    use talus_fly::fc_link::FcLink;
    use talus_fly::runner::Port;
    let link = Link::open(LinkSpec::UdpIn("127.0.0.1:0".parse().unwrap()));
    let addr = link.local_addr().unwrap();
    let mut port = FcLink::new(link, None);
    let (fc, stray) = (UdpSocket::bind("127.0.0.1:0").unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    for s in [&fc, &stray] {
        s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    }
    let gcs_hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..HEARTBEAT_DATA::default()
    });
    let fc_frame = Encoder::new(1, 1, None).encode(&heartbeat(), 0);
    let recv_all = |port: &mut FcLink, t: u64| {
        let mut got = Vec::new();
        for k in 0..20 {
            got.extend(port.recv(Micros(t + k)));
            std::thread::sleep(Duration::from_millis(5));
        }
        got
    };
    // A stray sender first: a ground station's heartbeat and garbage reach nobody.
    stray.send_to(&Encoder::new(255, 190, None).encode(&gcs_hb, 0), addr).unwrap();
    stray.send_to(b"not mavlink at all", addr).unwrap();
    assert!(recv_all(&mut port, S).is_empty());
    assert_eq!(port.fc(), None);
    // The FC speaks: locked, answered.
    fc.send_to(&fc_frame, addr).unwrap();
    assert_eq!(recv_all(&mut port, 2 * S), fc_frame);
    assert_eq!(port.fc(), Some(fc.local_addr().unwrap()));
    port.send(Micros(2 * S), b"to the fc");
    let mut buf = [0u8; 64];
    assert_eq!(fc.recv_from(&mut buf).map(|(n, _)| buf[..n].to_vec()).unwrap(), b"to the fc");
    // The stray sender now claims to be an FC: ignored while the FC is alive; answers go to the FC.
    stray.send_to(&fc_frame, addr).unwrap();
    fc.send_to(&fc_frame, addr).unwrap();
    assert_eq!(recv_all(&mut port, 3 * S), fc_frame, "only the FC's datagram comes through");
    port.send(Micros(3 * S), b"again");
    assert!(stray.recv_from(&mut buf).is_err(), "the stray sender hears nothing");
    assert_eq!(fc.recv_from(&mut buf).map(|(n, _)| buf[..n].to_vec()).unwrap(), b"again");
    assert!(port.ignored >= 3);
    assert!(port.take_log().iter().any(|l| l.contains("not the flight controller")));
}

/// A signal during a read (EINTR, as Ctrl-C at shutdown makes) is read again, not a link failure
/// that reopens the link; a reset connection is one.
#[test]
fn an_interrupted_read_is_not_a_link_failure() {
    use std::io::ErrorKind;
    use talus_fly::link::{ReadError, read_error};
    assert_eq!(read_error(ErrorKind::Interrupted), ReadError::Retry);
    assert_eq!(read_error(ErrorKind::WouldBlock), ReadError::Nothing);
    assert_eq!(read_error(ErrorKind::ConnectionRefused), ReadError::Nothing);
    assert_eq!(read_error(ErrorKind::ConnectionReset), ReadError::Failed);
    assert_eq!(read_error(ErrorKind::UnexpectedEof), ReadError::Failed);
}

/// ArduPilot's custom_mode 4 is GUIDED only on copters (on a plane it is another mode): a vehicle that
/// is not a multicopter gets no setpoint at all, and the ground station is told why.
#[test]
fn only_multicopters_are_steered() {
    let run = |mavtype: MavType| {
        let mut c = companion();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            ..match heartbeat() {
                MavMessage::HEARTBEAT(h) => h,
                _ => unreachable!(),
            }
        });
        let mut fc = Encoder::new(1, 1, None);
        let mut gcs = Encoder::new(255, 190, None);
        let user1 = talus_fly::codec::command_long(MavCmd::MAV_CMD_USER_1, [0.0; 2], 1, COMPONENT_ID, 0);
        let mut sent = Vec::new();
        for k in 1..40u64 {
            let t = Micros(k * 100_000);
            let mut out = c.on_bytes(t, &fc.encode(&hb, t.0));
            if k == 2 {
                out.extend(c.on_bytes(t, &gcs.encode(&user1, t.0)));
            }
            out.extend(c.poll(t));
            sent.extend(decode(&out));
        }
        sent
    };
    let setpoints =
        |m: &[MavMessage]| m.iter().filter(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))).count();
    assert!(setpoints(&run(MavType::MAV_TYPE_QUADROTOR)) > 0, "a copter in GUIDED is held");
    let plane = run(MavType::MAV_TYPE_FIXED_WING);
    assert_eq!(setpoints(&plane), 0);
    assert!(
        plane.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t) if String::from_utf8_lossy(&t.text.to_vec()).contains("not a multicopter"))),
        "told why"
    );
}

/// The count the flight companion takes of a hover's noise correlation (`correlated_px_of_m`, on
/// depth in metres, what `Companion::measure` calls on its first frame) agrees with `talus measure`'s:
/// on a yard frame with matcher-like noise (correlated over 5 px) many pixels share one independent
/// sample, on the same frame with white noise one, and the dataset written from the frame reports
/// the same count. (The companion's own hover is not run here: the SITL camera's noise is white.)
#[test]
fn the_flights_noise_count_matches_measure() {
    let p = talus_sim::synth::preset("field-swell-720p", 1).unwrap();
    let (w, h) = (p.scene.camera.width as usize, p.scene.camera.height as usize);
    let f = p.scene.render(7);
    let correlated = talus_measure::noise::correlated_px_of_m(w, h, &f.depth_m, &f.mask);
    let mut white = p.scene.clone();
    white.noise_corr_px = 0.0;
    let fw = white.render(7);
    let independent = talus_measure::noise::correlated_px_of_m(w, h, &fw.depth_m, &fw.mask);
    assert!(correlated > 3.0 && independent < 1.5, "correlated {correlated}, white {independent}");
    // The same frame as a dataset (millimetre depth PNG, the renderer's masks), through the binary.
    let dir = crate::support::tmp("hover-noise");
    crate::support::write_scene(&dir, &p.scene, 1, true);
    let out = crate::support::run(&["measure", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let offline = v["noise_correlated_px"].as_f64().unwrap();
    assert!((offline / f64::from(correlated) - 1.0).abs() < 0.1, "flight {correlated}, measure {offline}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Over a pile's flank a frame's fitted ground tilts toward the pile, and bare yard at the far
/// edges of the view then rises a metre above that plane. Such a region is no heap to fly to: seen
/// from above `big-pile`'s flank at its pattern height, level and heading every way, the view's
/// heaps all lie on the pile (centroid within its toe and a margin), and the pile itself is seen.
#[test]
fn the_far_edge_of_a_view_over_a_flank_is_no_heap() {
    use talus_fly::perception::{Heaps, flight_segment_config, perceive};
    let s = talus_sim::scenario::scenario("big-pile", Autopilot::ArduPilot).unwrap();
    let cam = talus_sim::camera::sitl_camera();
    let k = cam.spec.intrinsics().unwrap();
    let n = cam.noise.unwrap();
    let noise = talus_core::StereoNoise {
        sigma_disparity_px: n.sigma_disparity_px as f32,
        baseline_m: n.baseline_m as f32,
        correlated_px: 1.0,
    };
    // The pile: 8 m in radius about (3, 9.5) north-east of the start.
    let (centre, radius_m) = ([3.0f64, 9.5], 8.0);
    let seg = flight_segment_config();
    let (mut phantoms, mut on_pile) = (Vec::new(), 0);
    for (i, (r_m, bearing_deg, yaw_deg)) in
        [(4.0, 0.0, 0.0), (6.0, 90.0, 45.0), (6.0, 200.0, 180.0), (7.0, 300.0, 270.0), (5.0, 135.0, 90.0)]
            .into_iter()
            .enumerate()
    {
        let b = f64::to_radians(bearing_deg);
        let ned = [centre[0] + r_m * b.cos(), centre[1] + r_m * b.sin(), -11.5];
        let att = [0.0, 0.0, f64::to_radians(yaw_deg)];
        let depth = cam.render(&s.scene, &talus_sim::camera::camera_pose(ned, att), 100 + i as u64);
        let position = LocalPosition { ned_m: ned.map(|x| x as f32), vel_ms: [0.0; 3] };
        let (p, _) =
            perceive(k, &depth, &noise, Heaps::Segment(&seg), Micros(1_000_000), att.map(|x| x as f32), Some(position))
                .unwrap();
        for h in &p.heaps {
            let c = h.ned_m.unwrap();
            let d = (c[0] - centre[0]).hypot(c[1] - centre[1]);
            if d > radius_m + 2.0 {
                phantoms.push((i, c, h.footprint_m2, h.top_m));
            } else {
                on_pile += 1;
            }
        }
    }
    assert!(phantoms.is_empty(), "heaps off the pile: {phantoms:?}");
    assert!(on_pile >= 5, "the pile seen {on_pile} times in 5 views");
}
