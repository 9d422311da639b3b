use super::*;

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
    let spec = GridSpec {
        methods: vec![Preset::Girl],
        tasks: girl_envs::MT10_IDS.iter().map(|s| s.to_string()).collect(),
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
    };
    let norm = normalisation(&spec, &[], 1).unwrap();
    for id in girl_envs::MT10_IDS {
        assert_eq!(
            norm.normalise(id, 0.7).unwrap(),
            0.7,
            "{id}: a success rate"
        );
    }
}
