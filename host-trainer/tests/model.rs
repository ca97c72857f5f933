//! Properties of the float model the rest of the product relies on: causality and
//! independence of where a chunk starts (chunked training, exact streaming inference).

use burn::tensor::{Device, Distribution, Tensor, TensorData};
use host_trainer::backend::DEFAULT_BACKEND;
use host_trainer::model::{PiLongNet, Preset, SensorId};

fn setup() -> (PiLongNet, Device) {
    let device = DEFAULT_BACKEND.device();
    device.seed(11);
    let model = PiLongNet::new(&Preset::Tiny.config(6, 2.0), &device);
    (model, device)
}

fn values(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn changing_future_samples_never_changes_an_earlier_prediction() {
    let (model, device) = setup();
    let len = 150;
    let x = Tensor::<3>::random([1, len, 6], Distribution::Normal(0.0, 1.0), &device);
    let base = values(model.forward(x.clone(), 0, SensorId::TARGET).y);
    for cut in [40usize, 100, 149] {
        // Replace every sample from `cut` on with other values.
        let future =
            Tensor::<3>::random([1, len - cut, 6], Distribution::Normal(3.0, 2.0), &device);
        let changed = Tensor::cat(vec![x.clone().narrow(1, 0, cut), future], 1);
        let y = values(model.forward(changed, 0, SensorId::TARGET).y);
        for t in 0..cut {
            assert!(
                (y[t] - base[t]).abs() < 1e-5,
                "position {t} changed by a change at {cut}"
            );
        }
        assert!(
            (y[cut] - base[cut]).abs() > 1e-6,
            "the changed position itself must react"
        );
    }
}

#[test]
fn a_prediction_does_not_depend_on_the_chunk_start() {
    let (model, device) = setup();
    let rf = model.receptive_field();
    let n = 400;
    let series: Vec<f32> = (0..n * 6).map(|i| ((i as f32) * 0.37).sin()).collect();
    let x = Tensor::<3>::from_data(TensorData::new(series, [1, n, 6]), &device);
    let whole = values(model.forward(x.clone(), 1000, SensorId::SOURCE).y);
    // Chunks starting at other offsets, each long enough for a full receptive field.
    for start in [5usize, 37, 64, 130] {
        let len = n - start;
        let chunk = model.forward(
            x.clone().narrow(1, start, len),
            1000 + start as i64,
            SensorId::SOURCE,
        );
        let y = values(chunk.y);
        for p in (rf - 1)..len {
            let t = start + p;
            assert!(
                (y[p] - whole[t]).abs() < 1e-4,
                "position {t}: chunk from {start} gives {} vs {}",
                y[p],
                whole[t]
            );
        }
    }
}

#[test]
fn the_absolute_index_matters_through_the_dilation_pattern() {
    // Guard against a model that ignores `start`: shifting it by a non-multiple of the
    // dilation period changes outputs; by a multiple, it does not.
    let (model, device) = setup();
    let x = Tensor::<3>::random([1, 120, 6], Distribution::Normal(0.0, 1.0), &device);
    let period = model.config.dilation_period() as i64;
    let a = values(model.forward(x.clone(), 0, SensorId::SOURCE).y);
    let b = values(model.forward(x.clone(), period * 3, SensorId::SOURCE).y);
    let c = values(model.forward(x, 1, SensorId::SOURCE).y);
    assert!(a.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-6));
    assert!(a.iter().zip(&c).any(|(p, q)| (p - q).abs() > 1e-4));
}

#[test]
fn a_student_cut_out_of_the_teacher_is_the_teacher_at_full_width_and_loads_at_half() {
    use burn::module::Module;
    use host_trainer::model::slice::sliced;
    let device = DEFAULT_BACKEND.device();
    device.seed(5);
    let model = PiLongNet::new(&Preset::Edge.config(6, 2.0), &device);
    let x = Tensor::<3>::random([1, 60, 6], Distribution::Normal(0.0, 1.0), &device);
    let teacher = values(model.forward(x.clone(), 7, SensorId::TARGET).y);
    // Every unit kept: the same function, whatever the scores chose.
    let whole = sliced(&model, &model.config, &device).expect("same shapes");
    let y = values(whole.forward(x.clone(), 7, SensorId::TARGET).y);
    assert!(teacher.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-4));
    // Half the widths (the same two heads): a model of the student's shapes.
    let config = model.config.narrowed(1).expect("edge narrows");
    let half = sliced(&model, &config, &device).expect("same heads and blocks");
    let loaded = PiLongNet::new(&config, &device)
        .try_load_record(half.into_record())
        .expect("the cut has the student's shapes");
    let y = values(loaded.forward(x, 7, SensorId::TARGET).y);
    assert!(y.len() == teacher.len() && y.iter().all(|v| v.is_finite()));
    // Narrowed to 4 dimensions it keeps one head of two: no cut (distilled from scratch).
    let narrow = model.config.narrowed(3).expect("edge narrows thrice");
    assert_ne!(narrow.heads, model.config.heads);
    assert!(sliced(&model, &narrow, &device).is_none());
}
