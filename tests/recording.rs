//! Recordings: a mission trial recorded to MCAP reads back on every channel, and a file cut
//! short reads up to its last whole chunk.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use base64::Engine;
use capstan_agent::recording::{Recorder, Topic, read_recording, recording_metadata};
use capstan_harness::mission::{MissionFile, TrialConfig, run_trial};
use capstan_skills::CancelToken;

#[test]
fn a_mission_trial_reads_back_on_every_channel_and_a_cut_file_up_to_its_last_chunk() {
    let dir = std::env::temp_dir().join(format!("capstan-recording-{}", std::process::id()));
    let path = dir.join("coffee.mcap");
    // The settings as `capstan mission` writes them (this trial's verifier is ground truth; the
    // label only has to be carried).
    let verifier = "noisy (fp 0.25, fn 0.1)";
    let meta =
        BTreeMap::from([("command".to_string(), "test".to_string()), ("verifier".to_string(), verifier.to_string())]);
    let mut recorder = Some(Recorder::create(&path, &meta).unwrap());
    let mission = MissionFile::builtin("coffee").unwrap();
    let report =
        run_trial(&mission, 3, &TrialConfig::default(), &CancelToken::new(), &mut recorder, &mut |_| {}).unwrap();
    let written = recorder.as_ref().unwrap().messages();
    recorder.take().unwrap().finish(&serde_json::json!({"trials": 1})).unwrap();

    let all = read_recording(&path, &|_| true).unwrap();
    assert_eq!(all.truncated, None);
    // Everything handed to the recorder, and the summary that `finish` adds.
    assert_eq!(all.messages.len() as u64, written + 1);
    for topic in Topic::ALL.into_iter().filter(|t| *t != Topic::Model) {
        assert!(all.of(topic).next().is_some(), "nothing on {}", topic.name());
    }
    // Images and depth are PNG inside Foxglove's CompressedImage.
    for m in all.of(Topic::Image).chain(all.of(Topic::Depth)).take(20) {
        assert_eq!(m["format"], "png");
        let png = base64::engine::general_purpose::STANDARD.decode(m["data"].as_str().unwrap()).unwrap();
        assert_eq!(&png[..4], b"\x89PNG");
    }
    // One result per call, verdicts with their ground truth, one message per stage.
    assert_eq!(all.of(Topic::ToolResult).count(), report.episode.calls.len());
    let verdicts: Vec<&serde_json::Value> = all.of(Topic::Verdict).collect();
    assert_eq!(verdicts.len(), report.episode.calls.iter().map(|c| c.judgements.len()).sum::<usize>());
    assert!(verdicts.iter().all(|v| v["judgement"]["ground_truth"].is_boolean()));
    assert_eq!(all.of(Topic::Stage).count(), report.stages.len());
    let ends: Vec<&serde_json::Value> = all.of(Topic::Episode).filter(|e| e["event"] == "end").collect();
    assert_eq!(ends.len(), 1);
    assert_eq!(ends[0]["success"], report.success);

    // Cut the file at 60%: everything up to the last whole chunk before the cut reads back.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let partial = read_recording(&cut, &|t| t == Topic::ToolResult).unwrap();
    assert!(partial.truncated.is_some());
    let read: u64 = partial.counts.values().sum();
    assert!(read > written / 3 && read < written, "read {read} of {written} messages from 60% of the file");
    // The analysis reads both: one coffee trial, its stages, and the cut file named as truncated.
    let analysis = capstan_agent::analysis::Analysis::of_files(&[path.clone(), cut.clone()], &mut |_| {}).unwrap();
    let coffee = &analysis.missions["coffee"];
    assert_eq!(coffee.overall.trials, 1);
    assert_eq!(coffee.overall.successes, usize::from(report.success));
    assert_eq!(coffee.stages.len(), report.stages.len());
    assert_eq!(analysis.files[0].truncated, None);
    assert!(analysis.files[1].truncated.is_some());
    // The settings are read back from both files, and the trial is counted under its verifier.
    for file in [&path, &cut] {
        assert_eq!(recording_metadata(file).unwrap(), meta, "{}", file.display());
    }
    assert_eq!(analysis.missions_by_verifier["coffee"][verifier].trials, 1);
    let calls = report.episode.calls.len();
    assert!(analysis.skills.values().map(|k| k.success.trials).sum::<usize>() >= calls);
    // A file that is not MCAP is an error, not an empty recording.
    std::fs::write(dir.join("junk.mcap"), b"not an mcap file").unwrap();
    assert!(read_recording(&dir.join("junk.mcap"), &|_| true).is_err());
    // In an analysis it is listed as unreadable and the rest is still analysed.
    let with_junk =
        capstan_agent::analysis::Analysis::of_files(&[dir.join("junk.mcap"), path.clone()], &mut |_| {}).unwrap();
    assert!(with_junk.files[0].error.as_deref().is_some_and(|e| e.contains("not an MCAP file")));
    assert_eq!(with_junk.missions["coffee"].overall.trials, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_evaluation_records_each_episode_in_one_piece_with_any_number_of_workers() {
    let dir = std::env::temp_dir().join(format!("capstan-recording-eval-{}", std::process::id()));
    for jobs in [1, 2] {
        let path = dir.join(format!("eval-{jobs}.mcap"));
        let recorder = std::sync::Mutex::new(Recorder::create(&path, &BTreeMap::new()).unwrap());
        let config = capstan_harness::eval::EvalConfig {
            episodes: 4,
            jobs,
            ..capstan_harness::eval::EvalConfig::new(capstan_skills::CapTask::Pick)
        };
        let (results, _) =
            capstan_harness::eval::run_eval_recorded(&config, &CancelToken::new(), &|_, _| {}, Some(&recorder))
                .unwrap();
        recorder.into_inner().unwrap().finish(&serde_json::json!({})).unwrap();
        let read = read_recording(&path, &|t| matches!(t, Topic::Episode | Topic::Command)).unwrap();
        // start, its steps, end; never another episode's step in between.
        let mut open: Option<u64> = None;
        let mut ends = 0;
        for (topic, _, m) in &read.messages {
            match (topic, m["event"].as_str()) {
                (Topic::Episode, Some("start")) => {
                    assert!(open.is_none(), "episode {open:?} still open at another start ({jobs} jobs)");
                    open = m["index"].as_u64();
                }
                (Topic::Episode, Some("end")) => {
                    assert_eq!(open, m["index"].as_u64(), "{jobs} jobs");
                    assert_eq!(m["eval_task"], "pick");
                    open = None;
                    ends += 1;
                }
                (Topic::Command, _) => assert!(open.is_some(), "a step outside an episode ({jobs} jobs)"),
                _ => {}
            }
        }
        assert_eq!(ends, results.len());
        let analysis = capstan_agent::analysis::Analysis::of_files(&[path], &mut |_| {}).unwrap();
        assert_eq!(analysis.evals["pick"].success.trials, results.len());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
