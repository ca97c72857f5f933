//! The integer path end to end on a `tiny` run trained here: export is deterministic, the
//! engine agrees with the float model within the product's bounds, streaming equals a
//! full-history recomputation bit for bit, every corruption of a real blob is refused, bad
//! readings are faults that leave the state alone, and a step is fast.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use export::build::{self, BuildRequest};
use export::inspect;
use export::replay::{self, AnyEngine};
use export::verify;
use firmware_core::blob::{self, BlobError, HEADER_LEN};
use firmware_core::testing::{History, Position, evaluate};
use firmware_core::{EdgeEngine, InputError};
use host_trainer::data::{Schema, read_series};
use host_trainer::model::mask;
use host_trainer::model::{BlockConfig, BranchConfig};
use host_trainer::pipeline::{self, TrainRequest};
use host_trainer::sim::{Plant, simulate_into};
use host_trainer::train::{Method, Progress, Stage, TrainSettings};
use rand::{Rng, SeedableRng};

struct Quiet;

impl Progress for Quiet {
    fn stage(&self, _: usize, _: usize, _: Stage, _: usize, _: usize) {}
    fn step(&self, _: f32) {}
    fn should_stop(&self) -> bool {
        false
    }
}

/// A short simulated benchmark and a tiny run trained on it, shared by the tests.
fn fixture() -> &'static (tempfile::TempDir, PathBuf, Vec<u8>) {
    static F: OnceLock<(tempfile::TempDir, PathBuf, Vec<u8>)> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        let mut b = Plant::builtin();
        b.source_hours = 4.0;
        b.target_hours = 3.0;
        simulate_into(&b, &data, &|_| {}).unwrap();
        let run = dir.path().join("run");
        let bytes = train_tiny(&data, Method::PiLongnetCnn, [60, 30, 15], &run);
        (dir, run, bytes)
    })
}

/// Trains `method` at the `tiny` preset S -> T4 on the plant in `data` (one grid cell) into
/// `run`, and builds its blob.
fn train_tiny(data: &Path, method: Method, steps: [usize; 3], run: &Path) -> Vec<u8> {
    let mut s = TrainSettings::for_preset(host_trainer::model::Preset::Tiny, method);
    s.steps = steps;
    s.grid_align = vec![0.1];
    s.grid_physics = vec![1.0];
    pipeline::run_training(
        Some(&TrainRequest {
            source: data.join("S.csv"),
            target: data.join("T4.csv"),
            schema: Schema::simulator(),
            settings: s,
            out: run.to_path_buf(),
            preset_reason: None,
            more_sources: Vec::new(),
            force: false,
        }),
        None,
        None,
        &Quiet,
    )
    .unwrap();
    build::build(&BuildRequest::of(run)).unwrap()
}

fn write_blob(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn the_default_export_chooses_a_student_on_validation_and_verify_finds_its_float_model() {
    let (dir, run, dense) = fixture();
    let req = BuildRequest {
        dense: false,
        sweep: true,
        ..BuildRequest::of(run)
    };
    let (bytes, report) = build::build_reported(&req).unwrap();
    let choice = report
        .compression
        .clone()
        .expect("a default export reports its choice");
    // The run's network and both students, every one scored on validation and test.
    assert_eq!(choice.candidates.len(), 3, "{}", choice.table());
    assert!(choice.candidates.iter().all(|c| c.test_ratio.is_some()));
    let own = &choice.candidates[0];
    assert_eq!(own.blob_bytes, dense.len());
    assert!(
        (own.validation_ratio - 1.0).abs() < 0.02,
        "{}",
        choice.table()
    );
    for c in &choice.candidates[1..] {
        assert!(c.blob_bytes < own.blob_bytes && c.macs_per_step < own.macs_per_step);
        assert!(c.f32_ratio > own.f32_ratio, "{}", choice.table());
        // A student is another model: further from the run's float model than the run's own
        // blob, which differs from it by the integer rounding only.
        assert!(c.disagreement > own.disagreement, "{}", choice.table());
    }
    // Against its own float model the run's blob differs by rounding: a small share of the
    // float model's RMSE, on validation and on test alike.
    for d in [Some(own.disagreement), own.test_disagreement] {
        let d = d.expect("--sweep measures the test part too");
        assert!(d.is_finite() && d < 0.05, "{}", choice.table());
    }
    // The loss is held one paired standard error up, never below the plain ratio.
    for c in &choice.candidates {
        assert!(
            c.validation_ratio_upper >= c.validation_ratio - 1e-6,
            "{}",
            choice.table()
        );
        assert_eq!(
            c.within,
            c.validation_ratio_upper <= 1.0 + req.max_loss,
            "{}",
            choice.table()
        );
    }
    // The chosen one is the most compressed within the loss, the run's own when none is.
    let within: Vec<usize> = (1..3).filter(|&i| choice.candidates[i].within).collect();
    let expected = within
        .iter()
        .copied()
        .min_by_key(|&i| choice.candidates[i].blob_bytes)
        .unwrap_or(0);
    assert_eq!(choice.chosen, expected, "{}", choice.table());
    let c = &choice.candidates[choice.chosen];
    assert_eq!(c.blob_bytes, bytes.len());
    assert!(c.within);
    // Students are kept in the run and reproduced byte for byte when trained again.
    let students = run.join("students");
    assert_eq!(std::fs::read_dir(&students).unwrap().count(), 2);
    let again = build::build(&req).unwrap();
    assert!(again == bytes, "a rebuild from the kept students differs");
    let copy = dir.path().join("run-fresh-students");
    copy_dir(run, &copy);
    std::fs::remove_dir_all(copy.join("students")).unwrap();
    let fresh = build::build(&BuildRequest {
        run: copy.clone(),
        ..req.clone()
    })
    .unwrap();
    assert!(fresh == bytes, "students distilled twice differ");
    // The label weight is part of the student: distilled with the labels too it is another
    // model, kept beside the one distilled from the network alone (the default).
    let quarter = |distill_labels: f64| {
        build::build(&BuildRequest {
            run: copy.clone(),
            narrow: Some(2),
            distill_labels,
            ..req.clone()
        })
        .unwrap()
    };
    assert!(
        quarter(0.0) != quarter(1.0),
        "the label weight changed nothing"
    );
    let kept: Vec<String> = std::fs::read_dir(copy.join("students"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(kept.len(), 3, "{kept:?}");
    assert_eq!(kept.iter().filter(|n| n.ends_with("-l0.bpk")).count(), 2);
    // verify measures the blob against the float model it was quantized from.
    let blob = write_blob(dir.path(), "default.blob", &bytes);
    let v = verify::verify(run, &blob).unwrap();
    assert_eq!(v.float_model, c.name);
    assert!(v.passed, "{}", v.text());
    assert!(v.rmse_run_float > 0.0 && v.rmse_ratio_to_run > 0.0);
    // Without its student the blob cannot be verified, and says why.
    let lone = dir.path().join("run-no-students");
    copy_dir(run, &lone);
    std::fs::remove_dir_all(lone.join("students")).unwrap();
    if choice.chosen > 0 {
        let err = verify::verify(&lone, &blob).unwrap_err().to_string();
        assert!(err.contains("students"), "{err}");
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

#[test]
fn export_is_deterministic_and_pruning_shrinks_the_blob() {
    let (_, run, bytes) = fixture();
    let again = build::build(&BuildRequest::of(run)).unwrap();
    assert!(again == *bytes, "two builds of one run differ");
    let pruned = build::build(&BuildRequest {
        run: run.clone(),
        prune: 0.6,
        calib: None,
        fine_tune: 0,
        false_alarms_per_day: build::DEFAULT_FALSE_ALARMS_PER_DAY,
        bridge_max: export::quantize::DEFAULT_BRIDGE_MAX,
        allow_inexact: false,
        history: Vec::new(),
        ..BuildRequest::of(run)
    })
    .unwrap();
    let a = inspect::inspect_bytes(bytes).unwrap();
    let b = inspect::inspect_bytes(&pruned).unwrap();
    assert!(a.sparsity < 0.05, "unpruned sparsity {}", a.sparsity);
    assert!(b.sparsity > 0.5, "pruned sparsity {}", b.sparsity);
    assert!(
        b.blob_bytes < a.blob_bytes,
        "{} vs {}",
        b.blob_bytes,
        a.blob_bytes
    );
    assert!(b.layers.iter().any(|l| l.storage == "pruned"));
    assert!(a.f32_dense_bytes > a.blob_bytes);
    // The engine runs a pruned blob too.
    assert!(AnyEngine::load(&pruned).is_ok());
    // Bad requests are typed errors.
    assert!(matches!(
        build::build(&BuildRequest {
            run: run.clone(),
            prune: 1.5,
            calib: None,
            fine_tune: 0,
            false_alarms_per_day: build::DEFAULT_FALSE_ALARMS_PER_DAY,
            bridge_max: export::quantize::DEFAULT_BRIDGE_MAX,
            allow_inexact: false,
            history: Vec::new(),
            ..BuildRequest::of(run)
        }),
        Err(export::ExportError::BadArgument(_))
    ));
    // A student's start means nothing for the run's own dense blob.
    assert!(matches!(
        build::build(&BuildRequest {
            student_init: export::compress::StudentInit::Scratch,
            ..BuildRequest::of(run)
        }),
        Err(export::ExportError::BadArgument(_))
    ));
    // Neither does the students' label weight; and a weight is finite and not negative.
    for (dense, w) in [(true, 1.0), (false, -1.0), (false, f64::NAN)] {
        assert!(matches!(
            build::build(&BuildRequest {
                dense,
                distill_labels: w,
                ..BuildRequest::of(run)
            }),
            Err(export::ExportError::BadArgument(_))
        ));
    }
    assert!(
        build::build(&BuildRequest {
            run: run.join("missing"),
            prune: 0.0,
            calib: None,
            fine_tune: 0,
            false_alarms_per_day: build::DEFAULT_FALSE_ALARMS_PER_DAY,
            bridge_max: export::quantize::DEFAULT_BRIDGE_MAX,
            allow_inexact: false,
            history: Vec::new(),
            ..BuildRequest::of(run)
        })
        .is_err()
    );
}

#[test]
fn calibration_data_can_come_from_another_csv_and_a_failed_reload_changes_nothing() {
    let (dir, run, bytes) = fixture();
    let calib = |path: PathBuf| {
        build::build(&BuildRequest {
            run: run.clone(),
            prune: 0.0,
            calib: Some(path),
            fine_tune: 0,
            false_alarms_per_day: build::DEFAULT_FALSE_ALARMS_PER_DAY,
            bridge_max: export::quantize::DEFAULT_BRIDGE_MAX,
            allow_inexact: false,
            history: Vec::new(),
            ..BuildRequest::of(run)
        })
    };
    // The source line has the target's columns: its ranges give another, valid blob.
    let other = calib(dir.path().join("data/S.csv")).unwrap();
    assert!(other != *bytes);
    assert!(EdgeEngine::load(&other).is_ok());
    assert!(calib(dir.path().join("data/missing.csv")).is_err());

    // An engine before its blob refuses readings; a bad blob leaves a loaded engine as it was.
    let mut empty = EdgeEngine::EMPTY;
    assert_eq!(empty.push(0, &[1.0; 6]), Err(InputError::NoModel));
    let mut truncated = bytes.clone();
    truncated.pop();
    let mut e = EdgeEngine::load(bytes).unwrap();
    let before = e.push(0, &[5.0, 30.0, 0.5, 70.0, 1.0, 22.0]).unwrap();
    assert!(e.reload(&truncated).is_err());
    let mut fresh = EdgeEngine::load(bytes).unwrap();
    let _ = fresh.push(0, &[5.0, 30.0, 0.5, 70.0, 1.0, 22.0]);
    let x = [5.1, 30.0, 0.5, 70.0, 1.0, 22.0];
    assert_eq!(e.push(2000, &x), fresh.push(2000, &x), "state kept");
    assert!(before.confidence == firmware_core::Confidence::WarmingUp);
}

#[test]
fn fine_tuning_under_the_masks_keeps_them_and_does_not_lose_accuracy() {
    let (dir, run, _) = fixture();
    let build = |fine_tune| {
        build::build(&BuildRequest {
            run: run.clone(),
            prune: 0.6,
            calib: None,
            fine_tune,
            false_alarms_per_day: build::DEFAULT_FALSE_ALARMS_PER_DAY,
            bridge_max: export::quantize::DEFAULT_BRIDGE_MAX,
            allow_inexact: false,
            history: Vec::new(),
            ..BuildRequest::of(run)
        })
        .unwrap()
    };
    let (plain, tuned) = (build(0), build(30));
    assert!(plain != tuned, "fine-tuning changed nothing");
    // The masked weights stay zero through training and quantization.
    let s = inspect::inspect_bytes(&tuned).unwrap().sparsity;
    assert!(s > 0.5, "sparsity after fine-tuning {s}");
    let rmse = |bytes: &[u8], name| {
        let p = write_blob(dir.path(), name, bytes);
        verify::verify(run, &p).unwrap().rmse_int
    };
    let (a, b) = (rmse(&plain, "pruned.blob"), rmse(&tuned, "tuned.blob"));
    // The best of the fine-tuning steps by validation score, the pruned start included.
    assert!(b <= a * 1.05, "pruned {a:.4}, fine-tuned {b:.4}");
}

#[test]
fn int_engine_matches_the_float_model_within_bounds() {
    let (dir, run, bytes) = fixture();
    let path = write_blob(dir.path(), "tiny.blob", bytes);
    let r = verify::verify(run, &path).unwrap();
    assert_eq!(r.refused_rows, 0);
    assert!(r.rows > 1000);
    assert!(
        r.rmse_int <= verify::MAX_RMSE_RATIO * r.rmse_float,
        "rmse int {} float {}",
        r.rmse_int,
        r.rmse_float
    );
    assert!(r.p99_abs_diff <= r.p99_bound, "p99 {}", r.p99_abs_diff);
    assert!(r.passed);
}

/// The past as a plain list of every position, keys found with the float model's mask.
struct FullHistory<'a> {
    inputs: &'a [[i16; 8]],
    keys: &'a [Position<32, 4>],
    blocks: &'a [BlockConfig],
    t: usize,
}

impl History for FullHistory<'_> {
    fn input(&self, age: usize) -> &[i16] {
        if age == 0 || age > self.t {
            return &[];
        }
        &self.inputs[self.t - age]
    }

    fn key_value(&self, block: usize, slot: usize) -> Option<(&[i16], &[i16])> {
        let cfg = &self.blocks[block];
        let t = self.t as i64;
        (0..self.t as i64)
            .rev()
            .find(|&s| mask::slot(cfg, t, s) == Some(slot))
            .map(|s| {
                let p = &self.keys[s as usize];
                (&p.keys[block][..], &p.values[block][..])
            })
    }
}

#[test]
fn streaming_equals_a_full_history_recomputation_bit_for_bit() {
    let (_, run, bytes) = fixture();
    let info = host_trainer::run::RunDir(run.clone()).load_info().unwrap();
    let series = read_series(&info.target.path, &info.target.schema).unwrap();
    let mut engine = EdgeEngine::load(bytes).unwrap();
    let model = engine.model().clone();
    let blocks: Vec<BlockConfig> = model
        .blocks
        .iter()
        .map(|b| {
            BlockConfig::new(
                b.branches
                    .iter()
                    .map(|br| {
                        BranchConfig::new(
                            usize::from(br.keys) * usize::from(br.dilation),
                            usize::from(br.dilation),
                        )
                    })
                    .collect(),
            )
        })
        .collect();
    let n = 3 * engine.receptive_field() + 17;
    let mut inputs: Vec<[i16; 8]> = Vec::new();
    let mut positions: Vec<Position<32, 4>> = Vec::new();
    // The monotonicity probe runs in stages; each finished probe must equal a full
    // evaluation of its sample with the principal nudged.
    let stages = model.probe_stages();
    let every = usize::from(model.monitors.probe_every);
    assert!(stages > 1 && every >= stages);
    let mut pending: Vec<(usize, i32)> = Vec::new();
    let mut probes_checked = 0;
    for row in 0..n {
        let x = replay::readings(&series, row);
        let q = engine.quantize(&x).unwrap();
        let streamed = engine.push(replay::time_ms(&series, row), &x).unwrap();
        if row % every == 0 {
            let mut nudged = q;
            nudged[0] = nudged[0].saturating_add(model.input.nudge);
            let mut probe = Position::<32, 4>::new();
            let past = FullHistory {
                inputs: &inputs,
                keys: &positions,
                blocks: &blocks,
                t: row,
            };
            evaluate::<_, 32, 64, 4, 24>(&model, &past, &nudged, &mut probe);
            let shipped =
                model
                    .correction
                    .apply(probe.value_q16, &nudged, |age| match age.min(row) {
                        a if a == 0 || a > 16 => nudged[0],
                        a => inputs[row - a][0],
                    });
            let change = i64::from(shipped) - i64::from(streamed.value_q16);
            let sensitivity = model.monitors.sensitivity_scale.apply(change);
            pending.push((row + stages - 1, sensitivity));
        }
        if let Some(&(at, sensitivity)) = pending.first()
            && at == row
        {
            assert_eq!(
                streamed.scores.sensitivity_q16,
                sensitivity,
                "probe of sample {}",
                row + 1 - stages
            );
            pending.remove(0);
            probes_checked += 1;
        }
        let mut full = Position::<32, 4>::new();
        evaluate::<_, 32, 64, 4, 24>(
            &model,
            &FullHistory {
                inputs: &inputs,
                keys: &positions,
                blocks: &blocks,
                t: row,
            },
            &q,
            &mut full,
        );
        assert_eq!(streamed.value_q16, full.value_q16, "value at sample {row}");
        assert_eq!(streamed.delta_q16, full.delta_q16, "drift at sample {row}");
        inputs.push(q);
        positions.push(full);
    }
    assert!(
        probes_checked >= n / every - 1,
        "{probes_checked} probes checked"
    );
}

#[test]
fn every_bit_flip_and_truncation_of_a_real_blob_is_refused() {
    let (_, _, bytes) = fixture();
    assert!(EdgeEngine::load(bytes).is_ok());
    for i in 0..bytes.len() {
        for bit in 0..8 {
            let mut b = bytes.clone();
            b[i] ^= 1 << bit;
            assert!(
                EdgeEngine::load(&b).is_err(),
                "flip of bit {bit} of byte {i} accepted"
            );
        }
    }
    for n in 0..bytes.len() {
        assert!(
            matches!(
                EdgeEngine::load(&bytes[..n]),
                Err(BlobError::Truncated { .. } | BlobError::BadMagic)
            ),
            "truncation to {n} bytes"
        );
    }
}

#[test]
fn corrupted_payloads_with_valid_crcs_never_panic() {
    // Random edits of a real payload, re-wrapped with correct CRCs so that they reach the
    // decoder and the shape checks; whatever loads must also run without panicking.
    let (_, _, bytes) = fixture();
    let b = blob::open(bytes, &EdgeEngine::CAPACITY.dims).unwrap();
    let dims = b.dims;
    let payload = b.payload.to_vec();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut loaded = 0;
    for _ in 0..400 {
        let mut p = payload.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(0..p.len());
            p[i] = rng.random();
        }
        let mut buf = vec![0u8; HEADER_LEN + p.len() + 16];
        let n = blob::wrap(&dims, &p, &mut buf).unwrap();
        if let Ok(mut e) = EdgeEngine::load(&buf[..n]) {
            loaded += 1;
            for k in 0..100u64 {
                let _ = e.push(k * 2000, &[5.0, 30.0, 0.5, 70.0, 1.0, 22.0]);
            }
        }
    }
    // Most single-byte edits of weights still load: the test exercised the engine.
    assert!(loaded > 50, "only {loaded} corrupted payloads loaded");
}

#[test]
fn the_c_headers_and_inspects_input_ranges_are_what_the_engine_accepts() {
    let (_, run, bytes) = fixture();
    let header = export::c_array::for_run(run, bytes).unwrap();
    assert!(header.contains("#define CALIB_MODEL_PRESET CALIB_PRESET_EDGE"));
    let define = |name: &str| -> f32 {
        let line = header
            .lines()
            .find(|l| l.starts_with(&format!("#define {name} ")))
            .unwrap_or_else(|| panic!("no {name}"));
        line.rsplit(' ')
            .next()
            .unwrap()
            .trim_end_matches('f')
            .parse()
            .unwrap()
    };
    let engine = EdgeEngine::load(bytes).unwrap();
    let channels = engine.model().channels();
    let info = host_trainer::run::RunDir(run.clone()).load_info().unwrap();
    let series = read_series(&info.target.path, &info.target.schema).unwrap();
    let base = replay::readings(&series, 10);
    // `calib inspect` shows the same ranges, from the blob alone.
    let inspected = inspect::inspect_bytes(bytes).unwrap();
    assert_eq!(inspected.input_ranges.len(), channels);
    assert!(inspected.table().contains("inputs accepted"));
    // With the run it came from, the channels are named (the blob does not carry names).
    let named = inspected
        .clone()
        .named_by(run, std::path::Path::new("fixture.blob"))
        .unwrap();
    let norm = host_trainer::run::RunDir(run.clone()).load_norm().unwrap();
    assert_eq!(named.channels, norm.channels);
    assert!(
        named
            .table()
            .contains(&format!("channel 0 {}:", norm.channels[0]))
    );
    for ch in 0..channels {
        let (lo, hi) = (
            define(&format!("CALIB_MODEL_CHANNEL_{ch}_MIN")),
            define(&format!("CALIB_MODEL_CHANNEL_{ch}_MAX")),
        );
        let (ilo, ihi) = inspected.input_ranges[ch];
        assert!(
            (ilo as f32 - lo).abs() <= 1e-5 * (hi - lo)
                && (ihi as f32 - hi).abs() <= 1e-5 * (hi - lo),
            "channel {ch}: inspect {ilo} .. {ihi}, model.h {lo} .. {hi}"
        );
        let margin = 1e-3 * (hi - lo);
        for (v, accepted) in [
            (lo + margin, true),
            (hi - margin, true),
            (lo - margin, false),
            (hi + margin, false),
        ] {
            let mut x = base.clone();
            x[ch] = v;
            assert_eq!(
                engine.quantize(&x).is_ok(),
                accepted,
                "channel {ch} at {v} (range {lo} .. {hi})"
            );
        }
    }
}

#[test]
fn bad_readings_are_bridged_or_refused_as_typed_faults() {
    let (_, run, bytes) = fixture();
    let info = host_trainer::run::RunDir(run.clone()).load_info().unwrap();
    let series = read_series(&info.target.path, &info.target.schema).unwrap();
    let mut e = EdgeEngine::load(bytes).unwrap();
    for row in 0..100 {
        e.push(
            replay::time_ms(&series, row),
            &replay::readings(&series, row),
        )
        .unwrap();
    }
    let reference = e.clone();
    let t = replay::time_ms(&series, 100);
    let mut x = replay::readings(&series, 100);
    // A wrong channel count and a repeated time are refused and touch nothing.
    assert!(matches!(
        e.push(t, &x[..5]),
        Err(InputError::WrongChannelCount {
            expected: 6,
            found: 5
        })
    ));
    let good = replay::readings(&series, 100);
    let t99 = replay::time_ms(&series, 99);
    assert!(matches!(
        e.push(t99, &good),
        Err(InputError::TimeNotIncreasing { .. })
    ));
    let mut r = reference.clone();
    assert_eq!(e.clone().push(t, &good), r.push(t, &good));
    // A non-finite or out-of-range reading is bridged: the last accepted reading stands in,
    // the output says which fault it replaced, and the engine's context continues exactly
    // as on the held stream.
    x[2] = f32::NAN;
    let bridged = e.push(t, &x).unwrap();
    assert_eq!(bridged.bridged, Some(InputError::NotFinite { channel: 2 }));
    let mut held = reference;
    let held_out = held.push(t, &replay::readings(&series, 99)).unwrap();
    assert_eq!(bridged.value_q16, held_out.value_q16);
    let t101 = replay::time_ms(&series, 101);
    let mut y = replay::readings(&series, 101);
    y[2] = 1.0e6;
    let out_of_range = e.push(t101, &y).unwrap();
    assert_eq!(
        out_of_range.bridged,
        Some(InputError::OutOfRange { channel: 2 })
    );
    held.push(t101, &replay::readings(&series, 99)).unwrap();
    let t102 = replay::time_ms(&series, 102);
    let next = replay::readings(&series, 102);
    assert_eq!(e.push(t102, &next), held.push(t102, &next));
    // A gap restarts the engine (warm-up again); the reading is pushed again to begin.
    let late = t102 + 10_000;
    assert!(matches!(e.push(late, &good), Err(InputError::Gap { .. })));
    let first = e.push(late, &good).unwrap();
    assert_eq!(first.confidence, firmware_core::Confidence::WarmingUp);
    let mut fresh = EdgeEngine::load(bytes).unwrap();
    assert_eq!(fresh.push(late, &good), Ok(first));
}

#[test]
fn a_step_takes_well_under_the_design_bound() {
    // The design card's bound is 20 ms per step on the host (release build).
    let (_, run, bytes) = fixture();
    let info = host_trainer::run::RunDir(run.clone()).load_info().unwrap();
    let series = read_series(&info.target.path, &info.target.schema).unwrap();
    let mut e = AnyEngine::load(bytes).unwrap();
    let mut times = Vec::new();
    for row in 0..600 {
        let (t, x) = (
            replay::time_ms(&series, row),
            replay::readings(&series, row),
        );
        let start = Instant::now();
        let out = e.push(t, &x);
        times.push(start.elapsed().as_secs_f64());
        assert!(out.is_ok());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    assert!(median < 0.020, "median step {:.3} ms", median * 1e3);
}

/// RMSE of the engine's values against the references over `rows`.
fn rmse_over(
    values: &[Option<f64>],
    reference: &[Option<f32>],
    rows: std::ops::Range<usize>,
) -> f64 {
    let e: Vec<f64> = rows
        .filter_map(|r| Some(values[r]? - f64::from(reference[r]?)))
        .collect();
    (e.iter().map(|d| d * d).sum::<f64>() / e.len().max(1) as f64).sqrt()
}

#[test]
fn one_reference_point_after_a_maintenance_jump_restores_the_accuracy() {
    // A run of the product's default (`auto`: the best classical correction with the network
    // on top) on T4, a held-out stream of that line (another seed, 16 h), a +0.6 offset on the
    // principal reading from hour 8 (what a maintenance or a knock does), and one reference
    // measurement ten minutes later.
    let (dir, _, _) = fixture();
    let blob = train_tiny(
        &dir.path().join("data"),
        Method::Auto,
        [200, 100, 40],
        &dir.path().join("run-auto"),
    );
    let bytes = &blob;
    let data = dir.path().join("held-out");
    let mut plant = Plant::builtin();
    plant.seed = 7;
    plant.source_hours = 1.0;
    plant.target_hours = 16.0;
    simulate_into(&plant, &data, &|_| {}).unwrap();
    let series = read_series(&data.join("T4.csv"), &Schema::simulator()).unwrap();
    let dt = 2; // seconds per sample in the simulator
    let jump = 8 * 3600 / dt;
    let anchor_at = jump + 600 / dt;
    let after = anchor_at + 1..(anchor_at + 1 + 6 * 3600 / dt).min(series.len());
    let run = |anchor: bool, jumps: bool| -> Vec<Option<f64>> {
        let mut e = EdgeEngine::load(bytes).unwrap();
        let mut out = vec![None; series.len()];
        for row in 0..series.len() {
            let t = replay::time_ms(&series, row);
            let mut x = replay::readings(&series, row);
            if jumps && row >= jump {
                x[0] += 0.6;
            }
            let o = match e.push(t, &x) {
                Err(InputError::Gap { .. }) => e.push(t, &x),
                o => o,
            };
            out[row] = o.ok().map(|o| f64::from(o.value()));
            if anchor && row == anchor_at {
                let truth = series.reference[row].unwrap();
                let c = e.reference(t, truth).unwrap();
                assert_eq!(e.recalibration(), c);
                assert_eq!(c.gain_q16, 1 << 16, "one point moves the offset only");
            }
        }
        out
    };
    let anchored = run(true, true);
    let plain = run(false, true);
    let calm = run(false, false);
    let warm = 600;
    let before = rmse_over(&anchored, &series.reference, warm..jump);
    let fixed = rmse_over(&anchored, &series.reference, after.clone());
    let unfixed = rmse_over(&plain, &series.reference, after.clone());
    let no_jump = rmse_over(&calm, &series.reference, after.clone());
    eprintln!(
        "maintenance jump +0.6: RMSE before {before:.4}, over the 6 h after one reference point {fixed:.4}, without it {unfixed:.4}, without the jump {no_jump:.4}"
    );
    assert!(
        unfixed > 1.25 * before,
        "the jump shows without the reference: {unfixed}"
    );
    // One point moves the offset: it removes at least three quarters of what the jump added
    // over the same hours. (Not all of it: the network on top of the classical base answers a
    // shifted reading a little differently at each operating point.)
    assert!(
        fixed - no_jump <= (unfixed - no_jump) / 4.0,
        "{fixed} against {no_jump} without the jump and {unfixed} without the reference"
    );
    // Before the reference both runs are the same engine.
    assert_eq!(anchored[..=anchor_at], plain[..=anchor_at]);
}

#[test]
fn verify_counts_false_alarms_on_held_out_streams() {
    let (dir, run, bytes) = fixture();
    let path = write_blob(dir.path(), "held-out.blob", bytes);
    // Two recordings of the run's line the thresholds never saw (other seeds, 6 h each).
    let mut streams = Vec::new();
    for seed in [11, 12] {
        let data = dir.path().join(format!("stream-{seed}"));
        let mut plant = Plant::builtin();
        plant.seed = seed;
        plant.source_hours = 1.0;
        plant.target_hours = 6.0;
        simulate_into(&plant, &data, &|_| {}).unwrap();
        streams.push(data.join("T4.csv"));
    }
    let r = verify::verify_with(run, &path, &streams, None).unwrap();
    let h = r.held_out.clone().expect("held-out figures");
    assert_eq!(h.streams, 2);
    assert!((h.hours - 12.0).abs() < 0.01, "{}", h.hours);
    assert!(h.false_alarms_per_24h.is_finite());
    assert!(
        (h.false_alarms_per_24h - h.false_alarms as f64 / h.hours * 24.0).abs() < 1e-9,
        "{h:?}"
    );
    assert_eq!(h.refused_rows, 0);
    // The step detector's noise scale holds on streams it was not fitted on: no step alarm
    // in the clean 12 hours (a scale fitted too small would raise them by the hundred).
    assert_eq!(h.by_kind[3], 0, "{h:?}");
    // The +0.6 step is injected at 12 points of each held-out stream too (fewer where an
    // alarm was already raised), and pooled.
    let inj = &h.injected;
    assert!(inj.injections > 12 && inj.injections <= 24, "{inj:?}");
    assert!(inj.detected_promptly <= inj.detected && inj.detected <= inj.injections);
    assert_eq!(inj.offset_spreads, verify::OFFSET);
    assert_eq!(inj.shape, verify::Offset::Step(verify::OFFSET * r.spread));
    // The simulator's readings spread by about one unit: a spread-sized step is about +0.6.
    assert!((0.5..2.0).contains(&r.spread), "spread {}", r.spread);
    // Beside the test part's +0.6: smaller and negative steps and the slow ramp.
    let shapes: Vec<verify::Offset> = r.others.iter().map(|i| i.shape).collect();
    assert_eq!(shapes.len(), verify::OTHER_STEPS.len() + 1);
    assert!(matches!(
        shapes.last(),
        Some(verify::Offset::Ramp { total, samples }) if *total == verify::OFFSET * r.spread && *samples == 900
    ));
    // A ramp this slow never shows in the reading's one-step innovation: the step detector
    // does not catch it (another residual may, late, as drift).
    assert_eq!(
        r.others.last().unwrap().kinds[4],
        0,
        "{:?}",
        r.others.last()
    );
    assert!(
        r.text().contains("+0.60 spread (ramp ") && r.text().contains(" over 900 samples) at"),
        "{}",
        r.text()
    );
    assert!(
        r.text().contains("held out: 2 stream(s), 12.0 h"),
        "{}",
        r.text()
    );
    // The held-out streams get the smaller and negative steps too, at the same points.
    let held_sizes: Vec<f32> = h.others.iter().map(|i| i.offset_spreads).collect();
    assert_eq!(held_sizes, verify::OTHER_STEPS);
    assert!(h.others.iter().all(|i| i.injections == inj.injections));
    // `verify --step`: the main step in the reading's own units, on both parts.
    let asked = verify::verify_with(run, &path, &streams, Some(0.45)).unwrap();
    assert!(
        (asked.injected.offset - 0.45).abs() < 1e-5,
        "{:?}",
        asked.injected
    );
    let held = asked.held_out.unwrap().injected;
    assert!((held.offset - 0.45).abs() < 1e-5, "{held:?}");
    assert!((held.offset_spreads - 0.45 / r.spread).abs() < 1e-6);
    let err = verify::verify_with(run, &path, &[], Some(0.0)).unwrap_err();
    assert!(err.to_string().contains("--step 0"), "{err}");
    // Broken sensing paths beside the offsets: stuck, saturated at the training part's highest
    // reading, decoupled with the reading's own sample-to-sample noise. A saturated reading
    // jumps to the rail and the step alarm catches it in its own sample at every point; a
    // stuck one raises the stuck alarm; a decoupled one, which keeps its level and noise,
    // raises the decoupling alarm once the process moves (minutes, not samples), on the
    // held-out streams too, which the detector was not fitted on.
    let paths: Vec<verify::Offset> = r.broken_paths.iter().map(|i| i.shape).collect();
    assert!(
        matches!(
            paths[..],
            [verify::Offset::Stuck, verify::Offset::Saturated { level }, verify::Offset::Decoupled { sigma }]
                if level > 1.0 && sigma > 0.0 && sigma < 0.5 * r.spread
        ),
        "{paths:?}"
    );
    let saturated = &r.broken_paths[1];
    assert!(saturated.injections > 0);
    assert_eq!(
        saturated.detected_promptly, saturated.injections,
        "{saturated:?}"
    );
    assert_eq!(saturated.kinds[4], saturated.injections, "{saturated:?}");
    // A stuck reading raises the stuck alarm at every point, within the blob's stuck length
    // (the longest unchanged run of the clean parts, doubled, at least 10 samples).
    let stuck = &r.broken_paths[0];
    let bytes = std::fs::read(&path).unwrap();
    let after = AnyEngine::load(&bytes).map(|e| match e {
        AnyEngine::Edge(e) => e.model().monitors.stuck_after,
        AnyEngine::Paper(e) => e.model().monitors.stuck_after,
    });
    let after = usize::from(after.unwrap());
    assert!(after >= 10);
    assert_eq!(stuck.detected, stuck.injections, "{stuck:?}");
    assert_eq!(stuck.kinds[5], stuck.injections, "{stuck:?}");
    assert!(stuck.delay_max.unwrap() < after, "{stuck:?}");
    assert!(
        r.text().contains("broken sensing paths")
            && r.text().contains("stuck at its last reading at")
    );
    for decoupled in [&r.broken_paths[2], &h.broken_paths[2]] {
        assert!(decoupled.injections > 0, "{decoupled:?}");
        assert!(
            decoupled.kinds[6] * 4 >= decoupled.injections * 3,
            "the decoupling alarm at fewer than 3 in 4 points: {decoupled:?}"
        );
    }
    assert_eq!(h.broken_paths.len(), 3);
    assert!(verify::verify(run, &path).unwrap().held_out.is_none());
    // A recording of another shape is refused, naming it.
    let other = dir.path().join("other.csv");
    std::fs::write(
        &other,
        "time_s,raw,temp_body,reference\n0,1,20,1\n2,1,20,1\n4,1,20,1\n",
    )
    .unwrap();
    let err = verify::verify_with(run, &path, &[other], None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("other.csv"), "{err}");
}

#[test]
fn a_smaller_false_alarm_budget_sets_every_threshold_further_out() {
    let (_, run, _) = fixture();
    let monitors = |per_day: f64| {
        let bytes = build::build(&BuildRequest {
            false_alarms_per_day: per_day,
            ..BuildRequest::of(run)
        })
        .unwrap();
        let engine = EdgeEngine::load(&bytes).unwrap();
        let m = engine.model().monitors;
        (m.relax_q16, m.sensitivity_min_q16, m.ood_sq, m.step_h_q8)
    };
    let (strict, default, loose) = (monitors(0.01), monitors(1.0), monitors(1000.0));
    // Further out or equal (a clean value the fitting parts reached is always inside), and
    // strictly further for at least one residual between the extremes.
    for (a, b) in [(strict, default), (default, loose)] {
        assert!(
            a.0 >= b.0 && a.1 <= b.1 && a.2 >= b.2 && a.3 >= b.3,
            "{a:?} vs {b:?}"
        );
    }
    assert_ne!(strict, loose);
    // A budget that is not a positive number is refused, saying what to give.
    let err = build::build(&BuildRequest {
        false_alarms_per_day: 0.0,
        ..BuildRequest::of(run)
    })
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("--false-alarms-per-day 0 is not a positive number"),
        "{err}"
    );
}

#[test]
fn the_bridge_length_and_the_gap_limit_come_from_the_blob() {
    let (_, run, _) = fixture();
    let info = host_trainer::run::RunDir(run.clone()).load_info().unwrap();
    let series = read_series(&info.target.path, &info.target.schema).unwrap();
    // Consecutive NaN readings after a warm start, with blobs bridging 0, 1 and 5.
    let refused_after = |bridge_max: u8| {
        let bytes = build::build(&BuildRequest {
            bridge_max,
            ..BuildRequest::of(run)
        })
        .unwrap();
        let mut e = EdgeEngine::load(&bytes).unwrap();
        assert_eq!(e.model().input.bridge_max, bridge_max);
        let dt = e.model().input.dt_ms;
        assert_eq!(e.model().input.gap_ms, dt * 3 / 2);
        for row in 0..50 {
            e.push(
                replay::time_ms(&series, row),
                &replay::readings(&series, row),
            )
            .unwrap();
        }
        (50..60)
            .position(|row| {
                let mut x = replay::readings(&series, row);
                x[1] = f32::NAN;
                e.push(replay::time_ms(&series, row), &x).is_err()
            })
            .unwrap()
    };
    assert_eq!(refused_after(0), 0);
    assert_eq!(refused_after(1), 1);
    assert_eq!(refused_after(5), 5);
}

#[test]
fn a_blob_checked_against_another_run_is_refused() {
    let (dir, run, bytes) = fixture();
    let path = write_blob(dir.path(), "fixture-run.blob", bytes);
    // Another run on the same data (other steps: other weights, other settings).
    let other = dir.path().join("other-run");
    let other_bytes = train_tiny(
        &dir.path().join("data"),
        Method::PiLongnetCnn,
        [4, 2, 2],
        &other,
    );
    assert_ne!(EdgeEngine::load(&other_bytes).unwrap().model().run_id, 0);
    let err = verify::verify(&other, &path).unwrap_err().to_string();
    assert!(
        err.contains("fixture-run.blob") && err.contains("another run"),
        "{err}"
    );
    let err = export::latency::bench(&other, &path)
        .unwrap_err()
        .to_string();
    assert!(err.contains("another run"), "{err}");
    // Its own run accepts it.
    assert!(verify::verify(run, &path).is_ok());
}

#[test]
fn a_sampling_interval_the_millisecond_clock_cannot_hold_is_refused_at_export() {
    let (dir, run, _) = fixture();
    let copy = dir.path().join("half-ms-run");
    std::fs::create_dir_all(&copy).unwrap();
    for e in std::fs::read_dir(run).unwrap() {
        let e = e.unwrap();
        if e.path().is_file() {
            std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
        }
    }
    let info_path = copy.join("run.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
    info["model"]["dt_s"] = serde_json::json!(0.0005);
    std::fs::write(&info_path, serde_json::to_string(&info).unwrap()).unwrap();
    let err = build::build(&BuildRequest::of(&copy))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("0.0005 s") && err.contains("millisecond clock cannot hold"),
        "{err}"
    );
}

#[test]
fn history_recordings_fit_the_monitors_and_recordings_of_another_line_are_refused() {
    let (dir, run, bytes) = fixture();
    // Two more clean hours of the same line, another seed: what a user has without references.
    let hist = dir.path().join("history");
    let mut b = Plant::builtin();
    b.seed = 77;
    b.source_hours = 0.5;
    b.target_hours = 2.0;
    simulate_into(&b, &hist, &|_| {}).unwrap();
    let with = BuildRequest {
        history: vec![hist.join("T4.csv")],
        ..BuildRequest::of(run)
    };
    let (fitted, report) = build::build_reported(&with).unwrap();
    let m = report.monitors.expect("the monitors' fit is reported");
    assert_eq!(m.history_files, 1);
    assert!((m.history_hours - 2.0).abs() < 0.01, "{m:?}");
    assert!(m.target_hours > 0.5, "{m:?}");
    // The thresholds are fitted on more: a different blob, the same one every time, and the
    // false alarms its tails expect stay within the budget they were set for.
    assert!(fitted != *bytes, "the history changed nothing");
    assert!(build::build(&with).unwrap() == fitted, "two builds differ");
    let budget = build::DEFAULT_FALSE_ALARMS_PER_DAY;
    assert!(m.expected.total() <= budget + 1e-9, "{m:?}");
    // The thresholds count every clean hour they saw (the margin shrinks past a day of them:
    // the unit test of `thresholds::margin`).
    let hours = m.target_hours + m.history_hours;
    assert!((m.expected.hours - hours).abs() < 0.1, "{m:?}");
    let (_, plain) = build::build_reported(&BuildRequest::of(run)).unwrap();
    assert_eq!(plain.monitors.unwrap().history_hours, 0.0);
    // A recording sampled at another interval is refused by name, one of another shape too.
    let refused = |path: PathBuf| {
        build::build(&BuildRequest {
            history: vec![path],
            ..BuildRequest::of(run)
        })
        .map(|b| b.len())
        .unwrap_err()
    };
    let other = dir.path().join("other-shape.csv");
    std::fs::write(
        &other,
        "time_s,raw,temp_body,reference\n0,1,20,1\n2,1,20,1\n4,1,20,1\n",
    )
    .unwrap();
    let err = refused(other).to_string();
    assert!(err.contains("other-shape.csv"), "{err}");
    let text = std::fs::read_to_string(hist.join("T4.csv")).unwrap();
    let every_other: String = text
        .lines()
        .enumerate()
        .filter(|(i, _)| *i == 0 || i % 2 == 1)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    let slow = dir.path().join("slow.csv");
    std::fs::write(&slow, every_other).unwrap();
    match refused(slow.clone()) {
        export::ExportError::Recording { path, reason } => {
            assert_eq!(path, slow);
            assert!(
                matches!(reason, export::history::Mismatch::Interval { .. }),
                "{reason}"
            );
        }
        other => panic!("not refused as a recording: {other}"),
    }
}
