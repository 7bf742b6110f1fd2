//! The paper's two missions and a harder one from seeds, end to end on the simulated Stretch with the
//! offline planner, and malformed tool calls from a planner into the executor.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use capstan_agent::episode::EpisodeEnd;
use capstan_agent::executor::ReasonCode;
use capstan_harness::mission::{MissionFile, TrialConfig, TrialReport, run_trial, trial_executor};
use capstan_sim::mission::SceneFile;
use capstan_skills::CancelToken;
use proptest::prelude::*;

fn trial(mission: &str, seed: u64) -> TrialReport {
    let mission = MissionFile::builtin(mission).unwrap();
    run_trial(&mission, seed, &TrialConfig::default(), &CancelToken::new(), &mut None, &mut |_| {}).unwrap()
}

/// A report without its timings, to compare runs.
fn without_timing(mut r: TrialReport) -> TrialReport {
    r.episode.wall_s = 0.0;
    r
}

#[test]
fn the_coffee_mission_plans_the_four_calls_and_opens_the_cabinet() {
    let r = trial("coffee", 5);
    let tools: Vec<&str> = r.episode.calls.iter().map(|c| c.tool.as_str()).collect();
    // It looks first whether the cabinet door stands open; the look sees it shut, not open.
    assert_eq!(tools, ["look", "open", "pick", "drop", "close"], "{:#?}", r.episode.calls);
    assert_eq!(r.episode.calls[0].result.message, "I see: cabinet door, drawer");
    assert_eq!(r.episode.end, EpisodeEnd::Finished);
    // Pinned (defaults: map error and odometry drift): seed 5 reaches all four stages, the
    // first with the first call. Its drop failed until the physics step was refined (the bag
    // slipped out on the way); a failed drop is pinned in the clear-table test below.
    let reached: Vec<bool> = r.stages.iter().map(|s| s.reached).collect();
    assert_eq!(reached, [true, true, true, true], "{:#?}", r.episode.calls);
    assert_eq!(r.stages[0].at_call, Some(1));
    // Every verdict carries the ground truth beside it.
    assert!(r.episode.calls.iter().flat_map(|c| c.scored()).all(|j| j.ground_truth.is_some()));
}

#[test]
fn the_coffee_mission_succeeds_end_to_end_on_a_seed_where_it_did() {
    // Seed 0 (`capstan run`'s default) does all four stages with the defaults: open the door,
    // take the bag out, put it on the table, close the door, by physics.
    let r = trial("coffee", 0);
    assert!(r.success, "{:#?}", r.episode.calls);
    assert!(r.episode.calls.iter().all(|c| c.success), "{:#?}", r.episode.calls);
}

#[test]
fn the_cabinet_door_closes_in_one_attempt() {
    // The door left open by Open is closed in one pass of the Close skill, from a base station
    // chosen for the handle's whole way back (seeds 1 and 3 with the defaults). In seeds 0 and
    // 24 the views at fixed opening angles put the arm where the open door stood and swung it
    // wide before the first push, which then fell short (2 and 3 attempts); the executor now
    // looks first where its hand let go of the handle, and goes to the Close's start over the
    // door row.
    for seed in [0, 1, 3, 24] {
        let r = trial("coffee", seed);
        let close = r.episode.calls.iter().find(|c| c.tool == "close").expect("a close call");
        assert!(close.success, "seed {seed}: {close:#?}");
        assert_eq!(close.attempts, 1, "seed {seed}: {close:#?}");
    }
}

#[test]
fn a_bag_held_by_one_end_is_centred_over_the_table_before_it_is_let_go() {
    // Coffee seed 15: the bag hung 11 cm beside the fingers, towards the table's edge, and tipped
    // off it when let go. The hand now moves until depth shows the bag centred over the release
    // point, and the bag stays on the table.
    let r = trial("coffee", 15);
    let drop = r.episode.calls.iter().find(|c| c.tool == "drop").expect("a drop call");
    assert!(drop.success, "{drop:#?}");
    assert!(r.success, "{:#?}", r.episode.calls);
}

#[test]
fn the_mug_comes_out_of_the_drawer_onto_the_counter_and_the_drawer_closes() {
    // Seed 0 of the harder drawer mission does its four stages: the mug is seen from above
    // in the open drawer, picked between its walls, set on the counter, and the drawer shut.
    let r = trial("mug_drawer", 0);
    assert!(r.success, "{:#?}", r.episode.calls);
    let tools: Vec<&str> = r.episode.calls.iter().map(|c| c.tool.as_str()).collect();
    assert_eq!(tools, ["look", "open", "pick", "drop", "close"]);
}

#[test]
fn a_mug_under_the_edge_of_the_carcass_is_grasped_where_the_fingers_are_free() {
    // In seed 7 the open drawer leaves the mug 5 cm in front of the carcass top, with the
    // handle to the side. Pick started level with the mug, its fingertips (19 cm down the line
    // of sight) already at it; and closing across the mug's narrow side put the back finger
    // under the carcass top, which caught it and twisted the hand round, ten times. It now starts
    // above the drawer and closes the way depth shows both fingers free (in one attempt with the
    // grasp at the footprint's centre, in six with the grasp at the mug's bulk: not traced).
    let r = trial("mug_drawer", 7);
    let pick = r.episode.calls.iter().find(|c| c.tool == "pick").expect("a pick call");
    assert!(pick.success, "{pick:#?}");
    assert!(r.success, "{:#?}", r.episode.calls);
}

#[test]
fn an_open_drawer_is_closed_from_a_start_the_arm_reaches() {
    // In seed 13 the drawer the mug came out of stands out so far that the usual start, 0.37 m
    // in front of its handle, is nearer the base than the arm retracts: every start was out of
    // reach and Close failed without moving. It now starts nearer the handle (or from a station
    // farther out) and shuts the drawer in one attempt.
    let r = trial("mug_drawer", 13);
    assert!(r.success, "{:#?}", r.episode.calls);
    let close = r.episode.calls.iter().find(|c| c.tool == "close").expect("a close call");
    assert_eq!(close.attempts, 1, "{close:#?}");
}

#[test]
fn a_door_swung_wider_than_its_arc_says_is_found_from_further_back_and_closed() {
    // The arc an open door's handle is looked for on is drawn from the map and the handle's
    // closed sighting, and the base's odometry drifts between Open and Close. In set_table seed 5
    // the left door swings to its stop (1.9 rad) a decimetre beyond the arc: every view at
    // 0.35 m had its camera beside the handle or was out of reach; it failed unseen, without an
    // attempt. In seed 19 the handle shows only from 0.7 m, 0.15 m off its arc, which the close
    // views' tolerance would take for a point behind it. (Seed 8, pinned here before, takes
    // another way since the Drop centres what it holds: its handle is now seen 0.38 m off.)
    for seed in [5, 19] {
        let r = trial("set_table", seed);
        let closes: Vec<_> = r.episode.calls.iter().filter(|c| c.tool == "close").collect();
        assert_eq!(closes.len(), 2, "seed {seed}: {:#?}", r.episode.calls);
        for close in closes {
            assert!(close.success, "seed {seed}: {close:#?}");
        }
    }
}

#[test]
fn the_clear_table_mission_tries_every_object() {
    let r = trial("clear_table", 89);
    let picks = r.episode.calls.iter().filter(|c| c.tool == "pick").count();
    assert_eq!(picks, 5, "{:#?}", r.episode.calls);
    // Pinned: four objects reach the bin in seed 89; one drop misses. The failure comes back
    // typed and the episode goes on to the end. (Seeds 2 and 10, pinned before, put all five in
    // the bin since the hand's heading was kept while carrying and the support seen level; seed
    // 1 since stop 37's Pick and Drop changes.)
    let reached: Vec<bool> = r.stages.iter().map(|s| s.reached).collect();
    assert_eq!(reached, [true, true, true, true, false], "{:#?}", r.episode.calls);
    let failed: Vec<_> = r.episode.calls.iter().filter(|c| !c.success).collect();
    assert_eq!(failed.len(), 1, "{failed:#?}");
    assert_eq!((failed[0].tool.as_str(), failed[0].reason), ("drop", Some(ReasonCode::NotAchieved)));
    // With words for the planner.
    assert!(!failed[0].message.is_empty(), "{:?}", failed[0]);
    assert_eq!(r.episode.end, EpisodeEnd::Finished);
}

#[test]
fn a_bowl_pinched_at_its_rim_is_still_held() {
    // In clear_table seed 5 the orange bowl is held by its rim with the pads under 1.5 mm apart.
    // Drop once took that for a hand that had closed on nothing, called the bowl slipped out
    // and left it in the fingers; now it is carried to the bin and lands in it.
    let r = trial("clear_table", 5);
    assert!(r.episode.calls.iter().all(|c| c.reason != Some(ReasonCode::WrongHandState)), "{:#?}", r.episode.calls);
    let bowl = r.episode.calls.iter().position(|c| c.tool == "pick" && c.arguments["target"] == "orange bowl");
    let dropped = bowl.and_then(|k| r.episode.calls.get(k + 1));
    assert!(dropped.is_some_and(|c| c.tool == "drop" && c.success), "{:#?}", r.episode.calls);
}

#[test]
fn a_bin_hidden_behind_what_the_hand_holds_is_looked_at_again_before_the_release() {
    // In clear_table seed 21 the green box, held lengthwise before the camera, hid all but a
    // sliver of the bin's near rim from where the carry began, and the release point came out
    // on that rim: the box landed beside the bin. Now too little rim sends the robot to the
    // bin's own views and, where what it holds hides the rim from all of them (as here), to the
    // opening where the map has it.
    let r = trial("clear_table", 21);
    let box_at = r.episode.calls.iter().position(|c| c.tool == "pick" && c.arguments["target"] == "green box");
    let dropped = box_at.and_then(|k| r.episode.calls.get(k + 1));
    assert!(dropped.is_some_and(|c| c.tool == "drop" && c.success), "{:#?}", r.episode.calls);
}

#[test]
fn a_mission_trial_is_repeatable_from_its_seed() {
    let a = without_timing(trial("coffee", 2));
    let b = without_timing(trial("coffee", 2));
    assert_eq!(serde_json::to_value(&a).unwrap(), serde_json::to_value(&b).unwrap());
}

/// A call a careless or confused model might send.
fn malformed_call() -> impl Strategy<Value = (String, serde_json::Value)> {
    use serde_json::json;
    let unknown_tool = "[a-z_]{1,12}".prop_filter("not a tool", |s| {
        !["pick", "open", "close", "drop", "move_base", "look", "done"].contains(&s.as_str())
    });
    prop_oneof![
        (unknown_tool, any::<u8>()).prop_map(|(t, n)| (t, json!({ "target": n }))),
        prop_oneof![Just("pick"), Just("open"), Just("close")].prop_map(|t| (t.to_string(), json!({}))),
        (prop_oneof![Just("pick"), Just("open"), Just("close")], any::<i64>())
            .prop_map(|(t, n)| (t.to_string(), json!({ "target": n }))),
        (prop_oneof![Just("pick"), Just("open"), Just("close")], "[a-z ]{1,20}")
            .prop_map(|(t, s)| (t.to_string(), json!({ "target": format!("elephant {s}") }))),
        any::<bool>().prop_map(|b| ("move_base".to_string(), json!({ "forward_m": b }))),
        "[a-z]{1,8}".prop_map(|s| ("move_base".to_string(), json!({ "to": format!("garage {s}") }))),
        "[a-z]{1,8}".prop_map(|k| {
            let mut m = serde_json::Map::new();
            m.insert("target".into(), json!("elephant"));
            m.insert(format!("x_{k}"), json!(1));
            ("pick".to_string(), serde_json::Value::Object(m))
        }),
        Just(("drop".to_string(), json!("table"))),
        Just(("done".to_string(), json!({ "summary": ["not", "text"] }))),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn malformed_calls_get_field_level_errors_and_move_nothing((tool, arguments) in malformed_call()) {
        let (mut ex, _) = trial_executor(&SceneFile::builtin("kitchen").unwrap(), 0, &TrialConfig::default()).unwrap();
        let r = ex.execute_raw(&tool, &arguments);
        prop_assert!(!r.success, "{r:?}");
        prop_assert!(matches!(r.reason, Some(ReasonCode::InvalidCall | ReasonCode::UnknownTarget)), "{r:?}");
        prop_assert!(!r.message.is_empty());
        if r.reason == Some(ReasonCode::UnknownTarget) {
            // Names what there is, so the planner can correct itself.
            prop_assert!(r.message.contains("cabinet door") || r.message.contains("table"), "{}", r.message);
        }
        prop_assert_eq!(ex.actions(), 0);
    }
}

#[test]
fn ctrl_c_ends_the_episode_after_the_call_in_progress_and_budgets_end_it_too() {
    let mission = MissionFile::builtin("coffee").unwrap();
    // Ctrl-C during the first call: that call finishes, the robot stops, nothing else runs.
    let cancel = CancelToken::new();
    let c = cancel.clone();
    let r = run_trial(&mission, 0, &TrialConfig::default(), &cancel, &mut None, &mut |_| c.cancel()).unwrap();
    assert_eq!(r.episode.end, EpisodeEnd::Cancelled);
    assert_eq!(r.episode.calls.len(), 1);
    assert!(!r.success);
    // A budget of two calls ends the episode after two.
    let mut config = TrialConfig::default();
    config.executor.max_calls = 2;
    let r = run_trial(&mission, 0, &config, &CancelToken::new(), &mut None, &mut |_| {}).unwrap();
    assert_eq!(r.episode.end, EpisodeEnd::CallBudget);
    assert_eq!(r.episode.calls.len(), 2);
    assert!(r.episode.summary.contains('2'), "{}", r.episode.summary);
}

#[test]
fn what_is_carried_to_the_bin_passes_over_what_stays_on_the_counter() {
    // The bin stands beside the counter: the arm once carried each object there straight along
    // the front, out over the counter, and swept what stood between it and the bin along (in
    // clear_counter seed 7 the pink capsule pushed the yellow can 39 cm and the green ball 5 cm).
    // Now it rises and pulls back behind the front edge before the base drives.
    let scene = MissionFile::builtin("clear_counter").unwrap().scene_file().unwrap();
    let (mut ex, truth) = trial_executor(&scene, 7, &TrialConfig::default()).unwrap();
    let names: Vec<String> =
        truth.scene().unwrap().objects.iter().filter(|o| o.on_counter).map(|o| o.name.clone()).collect();
    let mut carried = Vec::new();
    for name in &names {
        if !ex.execute_raw("pick", &serde_json::json!({ "target": name })).success {
            continue;
        }
        let before = truth.scene().unwrap();
        let dropped = ex.execute_raw("drop", &serde_json::json!({ "place": "bin" }));
        assert!(dropped.success, "{dropped:?}");
        let after = truth.scene().unwrap();
        let moved_m = |o: &capstan_sim::truth::ObjectTruth| {
            (after.object(&o.name).unwrap().world_from_object.translation.vector
                - o.world_from_object.translation.vector)
                .norm()
        };
        let others: Vec<_> = before.objects.iter().filter(|o| o.on_counter && o.name != *name).collect();
        carried.push((name.clone(), others.iter().map(|o| moved_m(o)).fold(0.0, f64::max)));
    }
    assert_eq!(carried.len(), names.len(), "{carried:?}");
    let capsule = carried.iter().find(|(n, _)| n == "pink capsule").unwrap();
    assert!(capsule.1 < 0.01, "{carried:?}");
    // Pinned, and not yet right: the pink bottle, held by its body with the lift at its top,
    // hangs lower than the can in front of it is tall, and pulling back nudges the can 9 cm.
    let bottle = carried.iter().find(|(n, _)| n == "pink bottle").unwrap();
    assert!(bottle.1 < 0.15, "{carried:?}");
}

#[test]
fn an_object_at_the_back_of_the_table_is_reached_from_a_closer_station() {
    // In clear_table seed 42 the grey capsule lies at the back of the table: from the table's
    // station the arm stopped 2 cm short of it and 7 cm above it, every step down refused, and
    // closed on nothing ten times. Now the base stands closer by what the reach lacks.
    let r = trial("clear_table", 42);
    let capsule = r.episode.calls.iter().find(|c| c.tool == "pick" && c.arguments["target"] == "grey capsule");
    assert!(capsule.is_some_and(|c| c.success && c.attempts <= 2), "{capsule:?}");
}
