//! Recordings: `wmr sim` writes DIR/run.mcap that the mcap crate reads (one channel per
//! topic, each with a JSON Schema, one sensor sample and one command per cycle);
//! `wmr replay` reproduces a sim run bit for bit, catches a tampered one and refuses one
//! without the safety settings; `wmr report` draws its pictures; the stack recorder
//! records a live stack and counts gaps; every recording carries the 3D scene in Foxglove's well-known types, which the
//! Python `mcap` reader opens.

use serde_json::{Value, json};
use std::borrow::Cow;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use wmr_tests::prelude::*;

/// Runs `wmr sim --duration 5` (the default scenario) into `dir/run`.
fn sim(dir: &TempDir) -> PathBuf {
    let out = dir.join("run");
    let o = wmr(&[
        "sim",
        "--duration",
        "5",
        "--out",
        out.to_str().expect("utf-8 temp path"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = stdout(&o);
    assert!(stdout.contains("run.mcap"), "{stdout}");
    assert!(stdout.contains("report.md"), "{stdout}");
    out
}

fn cycles(run: &Path) -> u64 {
    summary(run)["cycles"].as_u64().unwrap()
}

#[test]
fn sim_recording_has_one_channel_per_topic_and_a_sample_and_command_per_cycle() {
    let dir = TempDir::new("rec-sim");
    let run = sim(&dir);
    let n = cycles(&run);
    assert_eq!(n, 5000);
    let bytes = std::fs::read(run.join("run.mcap")).unwrap();
    let summary = mcap::read::Summary::read(&bytes)
        .expect("summary reads")
        .expect("the file has a summary");

    // One channel per topic, each JSON with a JSON Schema named after its message.
    let topics: BTreeMap<String, (String, String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().expect("every channel has a schema");
            let parsed: Value = serde_json::from_slice(&schema.data).expect("schema is JSON");
            assert_eq!(parsed["type"], "object", "{}", c.topic);
            assert!(parsed["properties"].is_object(), "{}", c.topic);
            (
                c.topic.clone(),
                (
                    c.message_encoding.clone(),
                    schema.encoding.clone(),
                    schema.name.clone(),
                ),
            )
        })
        .collect();
    assert_eq!(
        summary.channels.len(),
        topics.len(),
        "a topic on two channels"
    );
    let expected = [
        ("/command", "WmrTorqueCommandV1"),
        ("/controller_status", "WmrControllerStatusV3"),
        ("/driver_state", "WmrDriverStateV1"),
        ("/scene/floor", "foxglove.SceneUpdate"),
        ("/scene/plan", "foxglove.SceneUpdate"),
        ("/scene/robot", "foxglove.SceneUpdate"),
        ("/sensor", "WmrSensorSampleV1"),
        ("/tf", "foxglove.FrameTransform"),
        ("/trajectory", "WmrTrajectoryChunkV1"),
        ("/truth", "WmrPlantTruthV1"),
    ];
    assert_eq!(
        topics.keys().map(String::as_str).collect::<Vec<_>>(),
        expected.map(|e| e.0)
    );
    for (topic, schema) in expected {
        let (enc, schema_enc, name) = &topics[topic];
        assert_eq!((enc.as_str(), schema_enc.as_str()), ("json", "jsonschema"));
        assert_eq!(name, schema, "{topic}");
    }

    // One sensor sample and one command per cycle, in order, the command answering it.
    let mut per_topic: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: Value = serde_json::from_slice(&m.data).expect("message is JSON");
        per_topic
            .entry(m.channel.topic.clone())
            .or_default()
            .push(v);
    }
    let sensor = &per_topic["/sensor"];
    let command = &per_topic["/command"];
    assert_eq!(sensor.len() as u64, n);
    assert_eq!(command.len() as u64, n);
    for (k, (s, c)) in sensor.iter().zip(command).enumerate() {
        assert_eq!(s["seq"].as_u64(), Some(k as u64));
        assert_eq!(c["seq"], s["seq"]);
        assert_eq!(c["sensor_stamp_ns"], s["stamp_ns"]);
    }
    for topic in ["/driver_state", "/truth", "/controller_status"] {
        assert_eq!(per_topic[topic].len() as u64, n, "{topic}");
    }
    // The plan: 5001 points in chunks of 1000.
    let chunks = &per_topic["/trajectory"];
    assert_eq!(chunks.len(), 6);
    let points: usize = chunks
        .iter()
        .map(|c| c["points"].as_array().unwrap().len())
        .sum();
    assert_eq!(points, 5001);
    // The scene: the floor and the plan's line once, the robot at 50 Hz (5 s of
    // stamps), a true and a measured transform each time.
    let scene = ["/scene/floor", "/scene/plan", "/scene/robot", "/tf"].map(|t| per_topic[t].len());
    assert_eq!(
        scene,
        [1, 1, 250, 499],
        "no measured pose before the first status"
    );
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, 5 * n + 6 + 751);

    // The run is described in the metadata.
    let run_meta = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == "wmr.run")
        .expect("wmr.run metadata");
    let m = mcap::read::metadata(&bytes, run_meta).unwrap();
    assert_eq!(m.metadata["controller"], "rmac-pid");
    assert_eq!(m.metadata["mode"], "sim");
    assert!(m.metadata["params"].contains("\"robot\""));
}

/// Copies an MCAP file with the recorded torque of command `index` changed by one bit.
fn tamper(src: &Path, dst: &Path, index: usize) {
    let bytes = std::fs::read(src).unwrap();
    let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
    let file = std::io::BufWriter::new(std::fs::File::create(dst).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    for idx in &summary.metadata_indexes {
        w.write_metadata(&mcap::read::metadata(&bytes, idx).unwrap())
            .unwrap();
    }
    let mut commands = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == "/command" {
            if commands == index {
                let mut v: Value = serde_json::from_slice(&m.data).unwrap();
                let tau = v["torque"][0].as_f64().unwrap();
                v["torque"][0] = Value::from(f64::from_bits(tau.to_bits() ^ 1));
                m.data = Cow::Owned(serde_json::to_vec(&v).unwrap());
            }
            commands += 1;
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn replay_reproduces_a_sim_run_and_catches_a_flipped_torque() {
    let dir = TempDir::new("rec-replay");
    let run = sim(&dir);
    let file = run.join("run.mcap");
    let o = wmr(&["replay", file.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("5000 commands"), "{}", stdout(&o));

    let tampered = dir.join("tampered.mcap");
    tamper(&file, &tampered, 1234);
    let o = wmr(&["replay", tampered.to_str().unwrap()]);
    let out = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{out}{}", stderr(&o));
    assert!(
        out.contains("mismatch") && out.contains("seq 1234"),
        "{out}"
    );

    // Not a run at all: exit 2 with one line.
    let o = wmr(&["replay", run.join("summary.json").to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("not a wmr run recording"), "{err}");
}

/// Copies an MCAP file with the `wmr.run` metadata as a wmr before the safety settings
/// were recorded wrote it: without `safety`.
fn without_safety(src: &Path, dst: &Path) {
    let bytes = std::fs::read(src).unwrap();
    let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
    let file = std::io::BufWriter::new(std::fs::File::create(dst).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    for idx in &summary.metadata_indexes {
        let mut m = mcap::read::metadata(&bytes, idx).unwrap();
        if m.name == "wmr.run" {
            assert!(m.metadata.remove("safety").is_some(), "no safety recorded");
        }
        w.write_metadata(&m).unwrap();
    }
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn replay_refuses_a_recording_without_the_safety_settings_in_one_line() {
    let dir = TempDir::new("rec-old");
    let out = dir.join("run");
    let o = wmr(&["sim", "--duration", "0.2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let old = dir.join("old.mcap");
    without_safety(&out.join("run.mcap"), &old);
    let o = wmr(&["replay", old.to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{}{err}", stdout(&o));
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains(old.to_str().unwrap()) && err.contains("wmr.run.safety is missing"),
        "{err}"
    );
    // The report still reads it: only a replay needs the settings.
    std::fs::copy(&old, out.join("run.mcap")).unwrap();
    let o = wmr(&["report", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
}

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    (info.width, info.height)
}

#[test]
fn report_draws_pictures_of_the_expected_size_and_refuses_a_directory_without_a_run() {
    let dir = TempDir::new("rec-report");
    let run = sim(&dir);
    let pictures = [
        ("path.png", PATH_SIZE),
        ("errors.png", ERRORS_SIZE),
        ("torques.png", TORQUES_SIZE),
    ];
    for (p, _) in &pictures {
        std::fs::remove_file(run.join(p)).unwrap();
    }
    std::fs::remove_file(run.join("report.md")).unwrap();
    let o = wmr(&["report", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    for (p, size) in pictures {
        let path = run.join(p);
        assert!(
            std::fs::metadata(&path).unwrap().len() > 1000,
            "{p} is empty"
        );
        assert_eq!(png_size(&path), size, "{p}");
    }
    assert!(
        !run.join("latency.png").exists(),
        "a sim run has no histograms"
    );
    let md = std::fs::read_to_string(run.join("report.md")).unwrap();
    for needle in [
        "](path.png)",
        "](errors.png)",
        "](torques.png)",
        "RMAC-PID + AFC",
        "φ_e %",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }

    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = wmr(&["report", empty.to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("not a run directory"), "{err}");
    assert!(
        std::fs::read_dir(&empty).unwrap().next().is_none(),
        "wrote into it"
    );
}

#[test]
fn stack_recorder_records_every_topic_and_counts_the_gaps() {
    use std::time::Duration;

    let id = stack_id("rec");
    let dir = TempDir::new("rec-stack");
    let path = dir.join("run.mcap");
    let mut scenario = paper_scenario();
    scenario.duration = 0.2;
    let info = RunInfo::new(&scenario, RunMode::Lockstep, &id, "test");
    let recorder = StackRecorder::spawn(&id, "recorder", &path, &info).expect("recorder starts");

    let node = Stack::join(&id, "publisher").unwrap();
    let plans = node.trajectory_publisher(300).unwrap();
    let sensor: Sender<SensorSample> = node.sender().unwrap();
    let driver: Sender<DriverState> = node.sender().unwrap();
    let truth: Sender<PlantTruth> = node.sender().unwrap();
    let header = TrajectoryHeader {
        plan_id: 1,
        sample_count: 201,
        stamp_ns: 1,
        join_t: 0.0,
        goal_id: 0,
    };
    let points: Vec<TrajectoryPoint> = (0..201)
        .map(|k| TrajectoryPoint {
            v: [
                k as f64 * 1e-3,
                0.1 * k as f64,
                0.0,
                0.0,
                0.1,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        })
        .collect();
    plans.publish(header, &points).unwrap();
    let odd_nan = f64::from_bits(0x7ff8_dead_beef_0001);
    let skipped = 100..110u64;
    for k in 0..200u64 {
        let stamp = 1_000_000 * (k + 1);
        driver
            .send(DriverState {
                seq: k,
                stamp_ns: stamp,
                t: k as f64 * 1e-3,
                ..DriverState::default()
            })
            .unwrap();
        truth
            .send(PlantTruth {
                seq: k,
                stamp_ns: stamp,
                ..PlantTruth::default()
            })
            .unwrap();
        if !skipped.contains(&k) {
            sensor
                .send(SensorSample {
                    seq: k,
                    stamp_ns: stamp,
                    t: k as f64 * 1e-3,
                    pose: [k as f64, -0.0, if k == 5 { odd_nan } else { 0.5 }],
                    ..SensorSample::default()
                })
                .unwrap();
        }
        if k % 4 == 3 {
            // Well inside the 16-sample subscriber buffers between the recorder's drains.
            std::thread::sleep(Duration::from_millis(4));
        }
    }
    plans.update_connections();
    std::thread::sleep(Duration::from_millis(50));
    let stats = recorder.finish().expect("recording finishes");
    drop((plans, sensor, driver, truth));
    drop(node);
    assert!(
        remove_stack_leftovers(&id).unwrap(),
        "a node of the test stack is still registered"
    );

    // Every seq is either recorded or counted as a gap; the skipped ticks are gaps.
    let s = &stats.topics["/sensor"];
    assert_eq!(s.recorded + s.gaps, 200, "{s:?}");
    assert!(s.gaps >= 10, "{s:?}");
    for topic in ["/driver_state", "/truth"] {
        let t = &stats.topics[topic];
        assert_eq!(t.recorded + t.gaps, 200, "{topic}: {t:?}");
        assert_eq!(t.out_of_order, 0, "{topic}: {t:?}");
    }
    assert!(stats.bytes > 0 && path.exists());

    // The file holds the typed messages back, bit for bit.
    let rec = read_recording(&path).expect("the recording reads");
    assert_eq!(rec.info.stack, id);
    assert_eq!(rec.plans.len(), 1);
    assert_eq!(rec.plans[0].header, header);
    assert_eq!(rec.plans[0].points, points);
    let seqs: BTreeSet<u64> = rec.sensor.iter().map(|s| s.seq).collect();
    assert_eq!(seqs.len() as u64, s.recorded);
    assert!(seqs.iter().all(|k| !skipped.contains(k)));
    for m in &rec.sensor {
        assert_eq!(m.pose[0], m.seq as f64);
        assert_eq!(m.pose[1].to_bits(), (-0.0f64).to_bits());
        let expect = if m.seq == 5 { odd_nan } else { 0.5 };
        assert_eq!(m.pose[2].to_bits(), expect.to_bits(), "seq {}", m.seq);
        assert_eq!(m.stamp_ns, 1_000_000 * (m.seq + 1));
    }
    assert_eq!(
        rec.driver_state.len() as u64,
        stats.topics["/driver_state"].recorded
    );
}

#[test]
fn a_lockstep_stack_run_is_recorded_and_replays_bit_for_bit() {
    let dir = TempDir::new("rec-lockstep");
    let out = dir.join("run");
    let o = wmr(&[
        "run",
        "--quiet",
        "--mode",
        "lockstep",
        "--trajectory",
        "figure8",
        "--duration",
        "3",
        "--stack",
        &stack_id("lock"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let said = stdout(&o);
    assert!(
        said.trim_end()
            .ends_with(&format!("report: {}", out.join("report.md").display())),
        "{said}"
    );
    let rec = read_recording(&out.join("run.mcap")).unwrap();
    // Lockstep: every cycle's sample and command, in order, none lost.
    assert_eq!(rec.sensor.len(), 3000);
    assert_eq!(rec.commands.len(), 3000);
    assert!(
        rec.commands
            .iter()
            .enumerate()
            .all(|(k, c)| c.seq == k as u64)
    );
    let r = wmr(&["replay", out.join("run.mcap").to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(0), "{}{}", stdout(&r), stderr(&r));
}

#[test]
fn a_realtime_recording_has_no_unexplained_gap_in_the_commands() {
    let dir = TempDir::new("rec-rt");
    let out = dir.join("run");
    let o = wmr(&[
        "run",
        "--quiet",
        "--trajectory",
        "figure8",
        "--duration",
        "3",
        "--stack",
        &stack_id("rt"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}\n{}", stderr(&o), stdout(&o));
    let rec = read_recording(&out.join("run.mcap")).unwrap();
    let summary = summary(&out);
    let stats = &summary["recording"]["topics"]["/command"];
    // Every command seq from the first to the last is in the file, or counted as a gap
    // (a tick the sensor skipped, a stale sample not commanded from, a sample the
    // controller superseded, or a sample the recorder lost).
    let seqs: Vec<u64> = rec.commands.iter().map(|c| c.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "commands out of order"
    );
    let missing: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum::<u64>() + seqs[0];
    assert_eq!(stats["recorded"].as_u64(), Some(seqs.len() as u64));
    assert_eq!(
        missing,
        stats["gaps"].as_u64().unwrap(),
        "gaps in the file do not match the recorder's count: {stats}"
    );
    // The console tells what the recorder lost, if it lost any (a debug build on a
    // busy machine often does): the sensor samples published and not in the file.
    let published = summary["samples"]["published"].as_u64().unwrap();
    let recorded = summary["recording"]["topics"]["/sensor"]["recorded"]
        .as_u64()
        .unwrap();
    assert_eq!(recorded as usize, rec.sensor.len());
    let said = stderr(&o);
    if published > recorded {
        let lost = published - recorded;
        assert!(
            said.contains(&format!(
                "the recording lost {lost} of {published} sensor samples"
            )),
            "{said}"
        );
    } else {
        assert!(!said.contains("the recording lost"), "{said}");
    }
    // The recorder's own cost is measured and reported.
    let load = &summary["recording"]["recorder"];
    assert!(load["cpu_ms"].as_f64().unwrap() > 0.0, "{load}");
    assert!(load["context_switches"].as_u64().unwrap() > 0, "{load}");
    // The plant received what was recorded: every recorded command (up to the end of
    // tracking) is counted by the plant.
    assert!(
        summary["samples"]["commands_at_plant"].as_u64().unwrap() >= seqs.len() as u64 - 5,
        "{}",
        summary["samples"]
    );
    for png in [
        "path.png",
        "errors.png",
        "torques.png",
        "latency.png",
        "period.png",
    ] {
        assert!(
            std::fs::metadata(out.join(png)).unwrap().len() > 1000,
            "{png}"
        );
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("(latency.png)") && md.contains("Deadline misses"),
        "{md}"
    );
}

/// The recordings written by `wmr` before its messages were encoded through serde
/// (`tests/fixtures/record/`, see the README there).
fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/record")
        .join(name)
}

const FIXTURES: [&str; 2] = ["sim.mcap", "lockstep.mcap"];

/// Writes `rec` again with today's recorder at `path`: the same run, plans, messages
/// (each channel's in recorded order, each at the log time it had) and metadata.
fn record_again(rec: &wmr::record::Recording, path: &Path) {
    use wmr::record::{LAYOUT_METADATA, RUN_METADATA, Recorder};
    let mut w = Recorder::create(path, &rec.info).unwrap();
    for (name, entries) in &rec.metadata {
        if name != RUN_METADATA && name != LAYOUT_METADATA {
            w.add_metadata(name, entries.clone()).unwrap();
        }
    }
    for p in &rec.plans {
        w.record_plan(&p.header, &p.points).unwrap();
    }
    for m in &rec.sensor {
        w.record(m, m.stamp_ns).unwrap();
    }
    for m in &rec.commands {
        w.record(m, m.sent_ns).unwrap();
    }
    for m in &rec.driver_state {
        w.record(m, m.stamp_ns).unwrap();
    }
    for m in &rec.truth {
        w.record(m, m.stamp_ns).unwrap();
    }
    for m in &rec.status {
        w.record(m, m.stamp_ns).unwrap();
    }
    for (m, t) in &rec.run_control {
        w.record(m, *t).unwrap();
    }
    for m in &rec.planner_status {
        w.record(m, m.stamp_ns).unwrap();
    }
    for m in &rec.estop {
        w.record(m, m.stamp_ns).unwrap();
    }
    w.finish().unwrap();
}

/// Per MCAP topic: (schema name, message encoding, schema encoding, channel metadata)
/// and every message's (log time, JSON bytes) in file order.
type Channels = BTreeMap<String, (ChannelKey, Vec<(u64, Vec<u8>)>)>;
type ChannelKey = (String, String, String, BTreeMap<String, String>);

/// Whether `topic` is one of the 3D scene's (which recordings from before it lack).
fn is_scene(topic: &str) -> bool {
    topic.starts_with("/scene/") || topic == "/tf"
}

/// The stack's own channels of a recording (its scene left out).
fn channels(path: &Path) -> Channels {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Channels::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let c = &m.channel;
        if is_scene(&c.topic) {
            continue;
        }
        let s = c.schema.as_ref().expect("every channel has a schema");
        let key = (
            s.name.clone(),
            c.message_encoding.clone(),
            s.encoding.clone(),
            c.metadata.clone(),
        );
        let entry = out.entry(c.topic.clone()).or_insert((key.clone(), vec![]));
        assert_eq!(entry.0, key, "{}: one channel per topic", c.topic);
        entry.1.push((m.log_time, m.data.into_owned()));
    }
    out
}

#[test]
fn recordings_from_before_the_serde_codec_read_the_same_and_are_written_the_same() {
    let dir = TempDir::new("rec-compat");
    for name in FIXTURES {
        let old_file = fixture(name);
        let old = wmr::record::read(&old_file).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            !old.plans.is_empty() && old.sensor.len() >= 290,
            "{name}: a short run"
        );
        let new_file = dir.join(name);
        record_again(&old, &new_file);
        let mut new = wmr::record::read(&new_file).unwrap();
        // The run's params are written whole: a recording from before a params key
        // existed reads with that key's default (compared in `info.params`) and is
        // written again with it, so only the metadata's text of them differs.
        let mut old = old;
        for r in [&mut new, &mut old] {
            let run = r.metadata.get_mut(wmr::record::RUN_METADATA).unwrap();
            assert!(run.remove("params").is_some(), "{name}: no params");
        }
        assert_eq!(new, old, "{name}: the messages read back differ");

        // Byte for byte the same JSON on the same channels, schema names unchanged; but
        // the controller's status, recorded as V2 before teleop, is written as V3 (its
        // four teleop fields, 0 in a V2 recording, added at the end).
        let (before, after) = (channels(&old_file), channels(&new_file));
        assert_eq!(
            before.keys().collect::<Vec<_>>(),
            after.keys().collect::<Vec<_>>(),
            "{name}: topics"
        );
        for (topic, (key, messages)) in &before {
            let (new_key, new_messages) = &after[topic];
            assert_eq!(new_messages.len(), messages.len(), "{name} {topic}");
            if key.0 == CONTROLLER_STATUS_V2 {
                assert_eq!(new_key.0, ControllerStatus::TYPE_NAME, "{name} {topic}");
                assert_eq!(
                    (&new_key.1, &new_key.2, &new_key.3),
                    (&key.1, &key.2, &key.3),
                    "{name} {topic}"
                );
                for (a, b) in messages.iter().zip(new_messages) {
                    let old = wmr::record::reader::status_v2(&a.1).unwrap();
                    let new = wmr::record::codec::from_slice::<ControllerStatus>(&b.1).unwrap();
                    assert_eq!((a.0, old), (b.0, new), "{name} {topic}");
                }
                continue;
            }
            assert_eq!(new_key, key, "{name} {topic}: schema, encodings, metadata");
            for (k, (a, b)) in messages.iter().zip(new_messages).enumerate() {
                assert!(
                    a == b,
                    "{name} {topic} message {k}:\n  before {} {}\n  after  {} {}",
                    a.0,
                    String::from_utf8_lossy(&a.1),
                    b.0,
                    String::from_utf8_lossy(&b.1)
                );
            }
        }
    }
    // The lockstep fixture has the stack's own topics too.
    let lockstep = channels(&fixture("lockstep.mcap"));
    for topic in ["/run_control", "/planner_status"] {
        assert!(lockstep.contains_key(topic), "{topic}");
    }
}

#[test]
fn a_new_sim_recording_has_the_layout_of_one_from_before_the_serde_codec() {
    let dir = TempDir::new("rec-compat-sim");
    let out = dir.join("run");
    let o = wmr(&[
        "sim",
        "--trajectory",
        "figure8",
        "--duration",
        "0.3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (before, after) = (
        channels(&fixture("sim.mcap")),
        channels(&out.join("run.mcap")),
    );
    // The status is V3 since teleop (V2 before).
    let layout = |c: &Channels| -> Vec<(String, String, usize)> {
        c.iter()
            .map(|(topic, ((schema, ..), m))| {
                let schema = if schema == CONTROLLER_STATUS_V2 {
                    ControllerStatus::TYPE_NAME
                } else {
                    schema
                };
                (topic.clone(), schema.to_string(), m.len())
            })
            .collect()
    };
    assert_eq!(layout(&after), layout(&before));
    let (old, new) = (
        wmr::record::read(&fixture("sim.mcap")).unwrap(),
        wmr::record::read(&out.join("run.mcap")).unwrap(),
    );
    assert_eq!(
        new.metadata.keys().collect::<Vec<_>>(),
        old.metadata.keys().collect::<Vec<_>>()
    );
    // The run's description gained two keys since: the safety settings (`safety`) and
    // the layout's scene the controller drives twists in (`scene`).
    let mut keys: Vec<&String> = old.metadata["wmr.run"].keys().collect();
    let (safety, scene) = ("safety".to_string(), "scene".to_string());
    keys.push(&safety);
    keys.push(&scene);
    keys.sort();
    assert_eq!(new.metadata["wmr.run"].keys().collect::<Vec<_>>(), keys);
    assert_eq!(old.info.safety, None);
    assert_eq!(new.plans[0].points.len(), old.plans[0].points.len());
}

/// Reads MCAP files with the Python `mcap` package and prints, per file, every message
/// as `[topic, schema name, log time, message]` grouped by topic in file order; with
/// `--no-scene` first, the stack's own topics only.
const PYTHON_READER: &str = r#"
import json, sys
from mcap.reader import make_reader
out = []
args = sys.argv[1:]
no_scene = args[:1] == ["--no-scene"]
for path in args[no_scene:]:
    topics = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if no_scene and (channel.topic.startswith("/scene/") or channel.topic == "/tf"):
                continue
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            json.loads(schema.data)
            topics.setdefault(channel.topic, []).append(
                [channel.topic, schema.name, message.log_time, json.loads(message.data)])
    out.append([m for t in sorted(topics) for m in topics[t]])
print(json.dumps(out))
"#;

#[test]
fn the_python_mcap_reader_reads_old_and_new_recordings_to_the_same_messages() {
    let has_mcap = Command::new("python3")
        .args(["-c", "import mcap"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_mcap {
        prerequisite_missing(
            "record: the Python mcap reader",
            "Python's mcap package",
            "python3 -m pip install mcap",
        );
        return;
    }
    let dir = TempDir::new("rec-python");
    for name in FIXTURES {
        let old_file = fixture(name);
        let old = wmr::record::read(&old_file).unwrap();
        let new_file = dir.join(name);
        record_again(&old, &new_file);
        let o = Command::new("python3")
            .args(["-c", PYTHON_READER, "--no-scene"])
            .arg(&old_file)
            .arg(&new_file)
            .output()
            .expect("run python3");
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let mut files: Vec<Vec<Value>> = serde_json::from_slice(&o.stdout).unwrap();
        // A V2 status is written again as V3, with its teleop fields at their defaults.
        for m in files[1]
            .iter_mut()
            .filter(|m| m[1] == ControllerStatus::TYPE_NAME)
        {
            m[1] = Value::from(CONTROLLER_STATUS_V2);
            let fields = m[3].as_object_mut().unwrap();
            for (k, zero) in [
                ("drive", json!(0)),
                ("guard", json!(0)),
                ("twist", json!([0.0, 0.0])),
                ("twist_target", json!([0.0, 0.0])),
            ] {
                assert_eq!(fields.remove(k), Some(zero), "{name}: {k}");
            }
        }
        let (before, after) = (&files[0], &files[1]);
        assert_eq!(after, before, "{name}: Python reads different messages");
        // What Python read is what the Rust reader read.
        let sensor: Vec<&Value> = before.iter().filter(|m| m[0] == "/sensor").collect();
        assert_eq!(sensor.len(), old.sensor.len(), "{name}");
        assert!(sensor.iter().all(|m| m[1] == "WmrSensorSampleV1"), "{name}");
        for (m, s) in sensor.iter().zip(&old.sensor) {
            assert_eq!(m[3]["seq"].as_u64(), Some(s.seq), "{name}");
            assert_eq!(m[2].as_u64(), Some(s.stamp_ns), "{name}: log time");
            let pose: Vec<f64> = m[3]["pose"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert_eq!(pose, s.pose.to_vec(), "{name}");
        }
        let total = old.sensor.len()
            + old.commands.len()
            + old.driver_state.len()
            + old.truth.len()
            + old.status.len()
            + old.run_control.len()
            + old.planner_status.len()
            + old.estop.len()
            + old
                .plans
                .iter()
                .map(|p| wmr::record::plan_chunks(p.points.len()))
                .sum::<usize>();
        assert_eq!(before.len(), total, "{name}: every message");
    }
}

/// Reads the scene channels of a recording with the Python `mcap` package and prints
/// `{topic: {schema, schema_encoding, message_encoding, title, messages: [[log time,
/// message]]}}`.
const PYTHON_SCENE_READER: &str = r#"
import json, sys
from mcap.reader import make_reader
out = {}
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
        if channel.topic == "/truth":
            out.setdefault("truth_times", []).append(message.log_time)
            continue
        if not (channel.topic.startswith("/scene/") or channel.topic == "/tf"):
            continue
        c = out.setdefault(channel.topic, {
            "schema": schema.name, "schema_encoding": schema.encoding,
            "message_encoding": channel.message_encoding,
            "title": json.loads(schema.data)["title"], "messages": []})
        c["messages"].append([message.log_time, json.loads(message.data)])
print(json.dumps(out))
"#;

/// `[x, y]` of a Foxglove point or position.
fn xy(p: &Value) -> [f64; 2] {
    [p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap()]
}

/// The heading of a Foxglove yaw quaternion.
fn heading(q: &Value) -> f64 {
    2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap())
}

/// Checks the scene of the recording at `path` (a run on the factory layout): the
/// well-known schemas, the floor and stations, the plan's line, and the robot moving
/// along it at about 50 Hz with its transforms: one for the first recorded `/truth`
/// sample of every 20 ms of its stamps (a recorder that lost samples on a busy machine
/// has fewer to draw from). Returns the robot's updates.
fn check_scene(path: &Path) -> usize {
    let o = Command::new("python3")
        .args(["-c", PYTHON_SCENE_READER])
        .arg(path)
        .output()
        .expect("run python3");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scene: Value = serde_json::from_slice(&o.stdout).unwrap();
    for (topic, schema) in [
        ("/scene/floor", "foxglove.SceneUpdate"),
        ("/scene/plan", "foxglove.SceneUpdate"),
        ("/scene/robot", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransform"),
    ] {
        let c = &scene[topic];
        assert_eq!(c["schema"], schema, "{topic}");
        assert_eq!(c["title"], schema, "{topic}: Foxglove's own schema");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["message_encoding"], "json", "{topic}");
    }
    let msgs = |t: &str| scene[t]["messages"].as_array().unwrap().clone();
    // The floor: its outline and every obstacle's, and the stations by name.
    let floor = &msgs("/scene/floor")[0][1]["entities"];
    assert_eq!(floor[0]["id"], "floor");
    assert!(floor[0]["lines"].as_array().unwrap().len() >= 2, "{floor}");
    assert_eq!(floor[0]["lines"][0]["type"], 1, "a line loop");
    assert_eq!(floor[1]["id"], "stations");
    let names: Vec<&str> = floor[1]["texts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["text"].as_str().unwrap())
        .collect();
    assert!(!names.is_empty() && names.iter().all(|n| !n.is_empty()));
    // The plan's line strip.
    let plan = &msgs("/scene/plan")[0][1]["entities"][0];
    assert_eq!(
        (plan["id"].as_str(), plan["lines"][0]["type"].as_u64()),
        (Some("plan"), Some(0))
    );
    let line: Vec<[f64; 2]> = plan["lines"][0]["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(xy)
        .collect();
    assert!(line.len() > 100, "{}", line.len());
    // The robot: at about 50 Hz of stamps, moving, and its Pc (P0 + d along the
    // heading) near the planned path of Pc throughout.
    let d = shared_types::params::Params::default().robot.cg_offset;
    let robot = msgs("/scene/robot");
    let times: Vec<u64> = robot.iter().map(|m| m[0].as_u64().unwrap()).collect();
    assert!(
        times.windows(2).all(|w| w[1] >= w[0] + 20_000_000),
        "at most 50 Hz"
    );
    let mut travelled = 0.0;
    let mut last: Option<[f64; 2]> = None;
    for m in &robot {
        let cube = &m[1]["entities"][0];
        assert_eq!(cube["id"], "robot");
        let p = xy(&cube["cubes"][0]["pose"]["position"]);
        let phi = heading(&cube["cubes"][0]["pose"]["orientation"]);
        let pc = [p[0] + d * phi.cos(), p[1] + d * phi.sin()];
        let off = line
            .iter()
            .map(|q| (q[0] - pc[0]).hypot(q[1] - pc[1]))
            .fold(f64::INFINITY, f64::min);
        assert!(off < 0.3, "Pc {pc:?} is {off} m off the plan");
        if let Some(l) = last {
            travelled += (p[0] - l[0]).hypot(p[1] - l[1]);
        }
        last = Some(p);
    }
    assert!(travelled > 0.5, "the robot moved {travelled} m");
    // Its transforms: world → base_link at the cube's pose, and the measured one.
    let tf = msgs("/tf");
    let true_tf: Vec<&Value> = tf
        .iter()
        .filter(|m| m[1]["child_frame_id"] == "base_link")
        .collect();
    assert_eq!(true_tf.len(), robot.len());
    let mut truth: Vec<u64> = scene["truth_times"]
        .as_array()
        .expect("the recording has /truth")
        .iter()
        .map(|t| t.as_u64().unwrap())
        .collect();
    truth.sort_unstable();
    let mut due = Vec::new();
    for t in truth {
        if due.last().is_none_or(|&l: &u64| t >= l + 20_000_000) {
            due.push(t);
        }
    }
    assert_eq!(
        times, due,
        "the robot at the first truth sample of every 20 ms"
    );
    assert!(
        tf.iter()
            .any(|m| m[1]["child_frame_id"] == "base_link_measured")
    );
    for (t, r) in true_tf.iter().zip(&robot) {
        assert_eq!(t[0], r[0], "same stamp");
        assert_eq!(t[1]["parent_frame_id"], "world");
        let cube = &r[1]["entities"][0]["cubes"][0]["pose"]["position"];
        assert_eq!(xy(&t[1]["translation"]), xy(cube));
    }
    robot.len()
}

#[test]
fn sim_and_stack_recordings_carry_the_scene_in_foxgloves_types_that_python_reads() {
    let has_mcap = Command::new("python3")
        .args(["-c", "import mcap"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_mcap {
        prerequisite_missing(
            "record: the Python mcap reader",
            "Python's mcap package",
            "python3 -m pip install mcap",
        );
        return;
    }
    // 8 s: the factory plan turns in place for its first 5 s, then drives.
    let dir = TempDir::new("rec-scene");
    let run = dir.join("sim");
    let o = wmr(&["sim", "--duration", "8", "--out", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(check_scene(&run.join("run.mcap")), 400, "8 s at 50 Hz");
    let out = dir.join("stack");
    let o = wmr(&[
        "run",
        "--quiet",
        "--duration",
        "8",
        "--stack",
        &stack_id("scene"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let n = check_scene(&out.join("run.mcap"));
    println!("realtime stack, 8 s: {n} robot updates in the recording");
}
