use super::*;

/// A one-method, one-seed grid of one-step runs on `tasks`.
fn one_seed(method: Preset, tasks: Vec<String>) -> GridSpec {
    GridSpec {
        methods: vec![method],
        tasks,
        seeds: vec![0],
        size: Size::Small,
        steps: 1,
        prefill: None,
        env_options: EnvOptions::default(),
        dinov2: None,
        eval_episodes: 1,
        dfm_horizons: vec![1],
        dfm_episodes: 1,
        overrides: vec![],
    }
}

#[test]
fn bridge_tasks_map_to_the_papers_table_and_native_ones_do_not() {
    assert_eq!(
        paper_name("dmc/acrobot-swingup_sparse").as_deref(),
        Some("acrobot-sparse")
    );
    assert_eq!(
        paper_name("dmc/Cheetah-Run-D").as_deref(),
        Some("cheetah-run-d")
    );
    assert_eq!(paper_name("mt10/push-v3").as_deref(), Some("push"));
    assert_eq!(paper_name("adroit/pen").as_deref(), Some("pen"));
    assert_eq!(paper_name("native/reach"), None);
    let t = NormalisationTable::paper();
    for id in girl_envs::DMC_IDS
        .iter()
        .chain(&girl_envs::DMC_DISTRACTOR_IDS)
        .chain(&girl_envs::ADROIT_IDS)
        .chain(&girl_envs::MT10_IDS)
    {
        let n = paper_name(id).unwrap();
        assert!(
            t.get(&n).is_ok() || id.starts_with("mt10/"),
            "{id} ({n}) is not in the paper's table"
        );
    }
    let spec = one_seed(
        Preset::Girl,
        girl_envs::MT10_IDS.iter().map(|s| s.to_string()).collect(),
    );
    let norm = normalisation(&spec, &[], 1).unwrap();
    for id in girl_envs::MT10_IDS {
        assert_eq!(
            norm.normalise(id, 0.7).unwrap(),
            0.7,
            "{id}: a success rate"
        );
    }
}

#[test]
fn a_task_without_a_reference_waits_for_its_first_finished_run() {
    let spec = one_seed(
        Preset::Dreamer,
        vec!["debug/line".into(), "native/reacher".into()],
    );
    // nothing finished: the native task has its reward's reference, debug/line none yet
    let norm = normalisation(&spec, &[], 2).unwrap();
    assert!(norm.get("native/reacher").is_ok());
    assert!(norm.get("debug/line").is_err());
    let random = random_return("debug/line", &spec.env_options, 2, 99).unwrap();
    let mut run = CellResult {
        method: Preset::Dreamer.name().into(),
        task: "debug/line".into(),
        seed: 0,
        env_steps: 1,
        wall_s: 0.0,
        final_return: random + 5.0,
        success_rate: None,
        dfm: BTreeMap::new(),
    };
    let norm = normalisation(&spec, std::slice::from_ref(&run), 2).unwrap();
    assert_eq!(norm.normalise("debug/line", random + 5.0).unwrap(), 1.0);
    // finished, but never above the random policy: no scale to normalise by
    run.final_return = random - 1.0;
    assert!(normalisation(&spec, &[run], 2).is_err());
}

#[test]
fn a_grid_may_change_its_axes_but_not_its_settings() {
    let out = std::env::temp_dir().join(format!("girl-grid-axes-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let three = one_seed(
        Preset::Dreamer,
        vec![
            "debug/line".into(),
            "native/reach".into(),
            "native/reacher".into(),
        ],
    );
    three.save_or_check(&out).unwrap();
    three.save_or_check(&out).unwrap();
    // narrowed to two tasks and grown by a seed and a method: accepted, and written
    let mut grown = three.clone();
    grown.tasks.remove(1);
    grown.seeds.push(1);
    grown.methods.push(Preset::Girl);
    grown.save_or_check(&out).unwrap();
    assert_eq!(GridSpec::load(&out).unwrap(), grown);
    assert_eq!(
        grown.axes_differing_from(&three),
        [
            "methods [Dreamer] → [Dreamer, GIRL]",
            "tasks [debug/line, native/reach, native/reacher] → [debug/line, native/reacher]",
            "seeds [0] → [0, 1]"
        ]
    );
    // another budget or override is another grid: refused by name, and the file is kept
    let mut other = grown.clone();
    other.steps = 2;
    other.overrides.push("eval_every=1".into());
    let err = other.save_or_check(&out).unwrap_err().to_string();
    assert!(err.contains("steps, overrides differ"), "{err}");
    assert_eq!(GridSpec::load(&out).unwrap(), grown);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_cell_another_runner_finished_before_the_lock_keeps_its_result() {
    let out = std::env::temp_dir().join(format!("girl-grid-race-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut spec = one_seed(Preset::Dreamer, vec!["native/reacher".into()]);
    spec.steps = 150;
    spec.prefill = Some(100);
    spec.overrides = vec!["batch=4".into(), "seq=8".into()];
    let cell = spec.cells().remove(0);
    let dir = spec.run_dir(&out, &cell);
    let rpath = result_path(&dir);
    let first = run_cell(&spec, &out, &cell, true).unwrap();
    // the other runner's result, written after this runner found none and before its lock
    let theirs = CellResult {
        wall_s: 1234.5,
        ..first
    };
    write_json(&rpath, &theirs).unwrap();
    let t = Trainer::open(&dir, spec.config(&cell).unwrap()).unwrap();
    let got = finish_cell(&spec, &cell, t, &rpath, Instant::now(), true).unwrap();
    assert_eq!(got, theirs);
    assert_eq!(
        load_result(&rpath).unwrap(),
        theirs,
        "result.json left as it was"
    );
    let _ = std::fs::remove_dir_all(&out);
}
