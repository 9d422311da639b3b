//! The grid examples' flags (examples/common): shards and specs are checked.

#[path = "../examples/common/mod.rs"]
mod common;

use std::path::PathBuf;

use common::{GridArgs, GridDefaults, ObsFlag};
use girl::presets::Preset;

#[test]
fn shards_and_specs_are_checked() {
    use clap::Parser;
    let d = GridDefaults {
        methods: vec![Preset::NoGround],
        tasks: vec!["native/reach".into()],
        obs: ObsFlag::State,
        steps: 100,
        paper_steps: 3_000_000,
        out: PathBuf::from("x"),
    };
    let a = GridArgs::parse_from(["x", "--shard", "1/3"]);
    assert_eq!(a.shard().unwrap(), (1, 3));
    for bad in ["3/3", "1", "a/b", "0/0"] {
        assert!(
            GridArgs::parse_from(["x", "--shard", bad]).shard().is_err(),
            "{bad}"
        );
    }
    let spec = GridArgs::parse_from(["x", "--methods", "girl,dreamer", "--seeds", "3"])
        .spec(&d)
        .unwrap();
    assert_eq!(spec.methods, vec![Preset::Girl, Preset::Dreamer]);
    assert_eq!(spec.seeds, vec![0, 1, 2]);
    assert_eq!(spec.cells().len(), 6);
    assert!(GridArgs::parse_from(["x", "--methods", "girl,girl"])
        .spec(&d)
        .is_err());
    let paper = GridArgs::parse_from(["x", "--paper"]).spec(&d).unwrap();
    assert_eq!((paper.steps, paper.seeds.len()), (3_000_000, 10));
    assert!(GridArgs::parse_from(["x", "--eval-episodes", "0"])
        .spec(&d)
        .is_err());
}
