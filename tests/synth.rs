//! `wbumi data synth` end to end: clips written as npz, read back by the motion module with
//! their category, deterministic by seed.

use wbumi::generator::synth::{SynthOptions, Synthesizer, CATEGORIES};
use wbumi::motion::npz;
use wbumi::robot::load_g1;

#[test]
fn synthesized_clips_are_written_read_back_and_reproducible() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-synth-{}", std::process::id()));
    let mut synth = Synthesizer::new(&model, &table).unwrap();
    let opts = SynthOptions {
        hours: 0.01,
        seed: 5,
    };
    let report = synth.run(&opts, &dir, |_| {}).unwrap();
    assert!(report.motion_s >= 36.0);
    assert_eq!(report.histogram.values().sum::<usize>(), report.clips);
    for f in &report.files {
        let m = npz::read(f).unwrap();
        assert_eq!(m.fps, 30.0);
        let c = m.category.clone().expect("category label");
        assert!(CATEGORIES.contains(&c.as_str()), "{c}");
    }
    let again = Synthesizer::new(&model, &table)
        .unwrap()
        .run(&opts, &dir.join("again"), |_| {})
        .unwrap();
    for (a, b) in report.files.iter().zip(&again.files) {
        assert_eq!(
            npz::read(a).unwrap().joint_pos,
            npz::read(b).unwrap().joint_pos
        );
    }
    assert!(synth
        .run(
            &SynthOptions {
                hours: -1.0,
                seed: 0
            },
            &dir,
            |_| {}
        )
        .is_err());
    std::fs::remove_dir_all(&dir).ok();
}
