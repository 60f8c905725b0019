//! Landmarks-to-weights benchmark: `cargo bench --bench l2w`.
//!
//! Writes a synthetic set of the default character (2,000 samples), then
//! prints, per variant (No-, Conv-, Full-Grouping): training samples/s on
//! burn's flex CPU backend (batch 16, Adam) and ONNX Runtime inference per
//! frame (one face per call, as the retarget runtime runs it, and batches of 64).

use facereel::character::Character;
use facereel::l2w::data::SynthSet;
use facereel::l2w::grouping::Grouping;
use facereel::l2w::{Aligned, Variant};
use facereel::models::l2w::Landmarks2Weights;
use facereel::synth::write::{write, Sources};
use facereel::synth::{Camera, Generator, Noise, PoseSource};
use facereel::train::l2w::net::L2wNet;
use facereel::train::l2w::{export, throughput, L2wConfig, Prepared};
use std::time::Instant;

fn main() {
    use burn::module::Module;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("syn");
    let gen = Generator::new(
        Character::default_character().unwrap(),
        PoseSource::default_source(),
        Camera::default(),
        Noise::default(),
    )
    .unwrap();
    let from = Sources {
        pose: "the default",
        noise: "the default",
    };
    write(&gen, &data, 2000, 0, false, from, &mut |_| {}).unwrap();
    let set = SynthSet::load(&data).unwrap();
    let grouping = Grouping::default_grouping().unwrap();
    let p = Prepared::new(&set, &grouping, [0.8, 0.1, 0.1]).unwrap();
    let faces: Vec<Aligned> = (0..256)
        .map(|i| {
            let s = set.sample_landmarks(i);
            std::array::from_fn(|k| [s[2 * k], s[2 * k + 1]])
        })
        .collect();
    println!(
        "variant          train samples/s   ort us/frame (1)   ort us/frame (batch 64)   params"
    );
    let mut full = None;
    for v in Variant::ALL {
        let config = L2wConfig::new(v);
        let train = throughput(&p, &config, 200).unwrap();
        let device = burn::tensor::Device::flex();
        let net = L2wNet::new(v, &grouping, &p.sources, &config.dims, &device).valid();
        let params = net.num_params();
        let bytes = export(
            &net,
            &[
                ("facereel.kind".into(), "l2w".into()),
                (
                    "facereel.targets".into(),
                    serde_json::to_string(&set.targets).unwrap(),
                ),
            ],
        )
        .unwrap();
        let path = dir.path().join(format!("{v}.onnx"));
        std::fs::write(&path, bytes).unwrap();
        let mut m = Landmarks2Weights::load(&path).unwrap();
        for f in faces.iter().take(20) {
            m.predict(f).unwrap();
        }
        let t = Instant::now();
        for f in &faces {
            m.predict(f).unwrap();
        }
        let one = t.elapsed().as_secs_f64() * 1e6 / faces.len() as f64;
        let t = Instant::now();
        for c in faces.chunks(64) {
            m.predict_batch(c).unwrap();
        }
        let batched = t.elapsed().as_secs_f64() * 1e6 / faces.len() as f64;
        println!(
            "{:<16} {:>15.0} {:>18.1} {:>25.1} {:>8}",
            v.title(),
            train,
            one,
            batched,
            params
        );
        if v == Variant::Full {
            full = Some((train, one));
        }
    }
    // The references: what the retargeting runtime has per frame at 30 fps,
    // and the default data set's size.
    if let Some((train, one)) = full {
        let budget = 1e6 / 30.0;
        println!();
        println!(
            "Full-Grouping through ort, one frame a call: {one:.1} us = {:.2}% of a 30 fps frame ({budget:.0} us)",
            100.0 * one / budget
        );
        println!(
            "Full-Grouping training: a 30,000-sample epoch (synth's default) in {:.1} s",
            30_000.0 / train
        );
    }
}
