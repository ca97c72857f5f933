//! The data flow of docs/design.md section 3 up to training input: simulate the benchmark, read
//! source and target back through the schema, fit normalisation on the source training part,
//! choose target labels and cut causal chunks. Checks what later stages rely on.

use host_trainer::data::{
    LabelPolicy, NormStats, Schema, Split, SplitFractions, causal_chunks, label_mask, read_series,
};
use host_trainer::sim::{Plant, simulate_into};

#[test]
fn simulate_read_normalise_mask_and_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let mut bench = Plant::builtin();
    bench.source_hours = 4.0;
    bench.target_hours = 3.0;
    simulate_into(&bench, dir.path(), &|_| {}).unwrap();

    let schema = Schema::simulator();
    let source = read_series(&dir.path().join("S.csv"), &schema).unwrap();
    let target = read_series(&dir.path().join("T4.csv"), &schema).unwrap();
    assert_eq!(source.len(), bench.samples_of(bench.line("S").unwrap()));
    assert_eq!(target.dt_s, bench.dt_s);
    assert_eq!(target.segments, vec![0..target.len()]);
    assert_eq!(source.channel_names, target.channel_names);

    let s_split = Split::chronological(source.len(), &SplitFractions::default());
    let stats = NormStats::fit(&source, s_split.train.clone());
    let t_inputs = stats.apply(&target);
    assert_eq!(t_inputs.len(), target.channels());
    // The target is mapped with the source's statistics (its own gain and offset stay
    // visible to the model), not refitted.
    for i in [0, target.len() / 2, target.len() - 1] {
        let want = (target.principal()[i] - stats.center[0]) / stats.scale[0];
        assert_eq!(t_inputs[0][i], want);
    }
    assert_ne!(stats, NormStats::fit(&target, 0..target.len()));

    let t_split = Split::chronological(target.len(), &SplitFractions::default());
    let mask = label_mask(
        &target,
        t_split.train.clone(),
        0.08,
        LabelPolicy::RandomStratified,
        0,
    )
    .unwrap();
    assert!(mask.rows.iter().all(|r| t_split.train.contains(r)));

    // Chunks over the training part: each labelled row is an output of exactly one chunk.
    let rf = 64;
    let chunks = causal_chunks(t_split.train.clone(), &target.segments, rf, 256);
    for &r in &mask.rows {
        assert_eq!(chunks.iter().filter(|c| c.output.contains(&r)).count(), 1);
    }
    for c in &chunks {
        assert_eq!(
            c.context_start,
            c.output.start.saturating_sub(rf - 1).max(c.segment_start)
        );
        assert!(
            c.input().end <= t_split.validation.start,
            "a training chunk reads validation rows"
        );
    }
}
