//! Expression-solver benchmark: `cargo bench --bench solver`.
//!
//! On the sample catalog's real faces (py-feat's clips through the face
//! stage), the time per frame of each way `retarget` and the TUI turn a face
//! record into expression weights, one frame a call as they run it:
//! - the neutral correction plus the Full-Grouping network through ONNX
//!   Runtime (goal: under 0.5 ms), and the network alone (`--neutral off`);
//! - the per-frame fit (`--solver fit`, goal: under 2 ms);
//!
//! beside the rest of the frame's time measured in the same run: the face
//! stage on one worker (decode at 30 fps, detection, landmarks, iris,
//! alignment, pose), from `facereel decode --workers 1` of the same clips.
//! The network's weights are its initial ones (its speed does not depend on
//! training).

use facereel::catalog::Catalog;
use facereel::character::Character;
use facereel::l2w::eval::catalog_faces;
use facereel::l2w::grouping::Grouping;
use facereel::l2w::solver::{catalog_neutral, ExpressionSolver, Neutral, Solver};
use facereel::l2w::Variant;
use facereel::models::l2w::Landmarks2Weights;
use std::time::Instant;

mod common;

use common::sample_catalog;

fn main() {
    use burn::module::Module;
    let dir = tempfile::tempdir().unwrap();
    let db = sample_catalog(dir.path(), None);
    let t = Instant::now();
    common::run(&db, &["decode", "--workers", "1"]);
    let decode_s = t.elapsed().as_secs_f64();
    let cat = Catalog::open_read(&db).unwrap();
    let frames: u64 = cat
        .clips(&Default::default())
        .unwrap()
        .iter()
        .map(|c| c.frame_count as u64)
        .sum();
    let faces = catalog_faces(&cat, &[]).unwrap();
    assert!(faces.len() > 300, "{} faces", faces.len());
    let character = Character::default_character().unwrap();

    // A Full-Grouping network of the default character, as `train l2w`
    // exports it.
    let grouping = Grouping::default_grouping().unwrap();
    let targets: Vec<String> = character.names().iter().map(|s| s.to_string()).collect();
    let names: Vec<&str> = targets.iter().map(String::as_str).collect();
    let sources = grouping.resolve(&names).unwrap();
    let config = facereel::train::l2w::L2wConfig::new(Variant::Full);
    let device = burn::tensor::Device::flex();
    let net = facereel::train::l2w::net::L2wNet::new(
        Variant::Full,
        &grouping,
        &sources,
        &config.dims,
        &device,
    )
    .valid();
    let bytes = facereel::train::l2w::export(
        &net,
        &[
            ("facereel.kind".into(), "l2w".into()),
            (
                "facereel.targets".into(),
                serde_json::to_string(&targets).unwrap(),
            ),
        ],
    )
    .unwrap();
    let model = dir.path().join("full.onnx");
    std::fs::write(&model, bytes).unwrap();

    let per_frame = |solver: Solver, neutral: Neutral| -> f64 {
        let net = (solver == Solver::Network).then(|| Landmarks2Weights::load(&model).unwrap());
        let mut s = ExpressionSolver::new(net, &character, solver, neutral).unwrap();
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let mut actor = String::new();
            let t = Instant::now();
            for f in &faces {
                if f.actor != actor {
                    // As retarget does per clip: the actor's neutral, from
                    // the catalog, counted in the time.
                    actor = f.actor.clone();
                    let n = match neutral {
                        Neutral::Actor => catalog_neutral(&cat, &actor, s.fitter()).unwrap(),
                        _ => None,
                    };
                    s.start(n);
                }
                s.weights(&f.record).unwrap();
            }
            best = best.min(t.elapsed().as_secs_f64() * 1e3 / faces.len() as f64);
        }
        best
    };
    let net_corrected = per_frame(Solver::Network, Neutral::Actor);
    let net_alone = per_frame(Solver::Network, Neutral::Off);
    let fit = per_frame(Solver::Fit, Neutral::Actor);
    let stage = decode_s * 1e3 / frames as f64;
    println!(
        "expression solvers on {} real faces, one frame a call, best of 3 (ms/frame):",
        faces.len()
    );
    println!("  neutral correction + network (ort)   {net_corrected:>7.3}   goal < 0.5");
    println!("  network alone (--neutral off)         {net_alone:>7.3}");
    println!("  per-frame fit (--solver fit)          {fit:>7.3}   goal < 2");
    println!(
        "  the rest of the frame: decode + face stage, one worker ({frames} frames)   {stage:>7.3}"
    );
    println!(
        "correction + network / face stage: {:.3}; fit / face stage: {:.3}",
        net_corrected / stage,
        fit / stage
    );
}
