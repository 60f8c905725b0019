//! Export benchmark: `cargo bench --bench export`.
//!
//! Builds the sample catalog of real footage in a temporary folder as
//! scripts/demo.sh does (py-feat's WolfgangLanger_Pexels.mp4 cut into a
//! `closed` and an `open` clip of one actor, single_face.mp4 as an `open`
//! clip of a second actor), decodes it with the face stage, then prints the
//! exported samples (PNG files: two eye crops and one face crop per frame
//! with a face) per second of `facereel export`, best of 3, in-process: plan,
//! decode of every clip once, crops, PNG encoding, hashes, manifest, rename.

use facereel::catalog::Catalog;
use facereel::dataset::{self, Options};
use std::time::Instant;

mod common;

use common::{run, sample_catalog};

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let db = sample_catalog(dir.path(), None);
    let t = Instant::now();
    run(&db, &["decode"]);
    let decode_s = t.elapsed().as_secs_f64();

    let cat = Catalog::open(&db).unwrap();
    let options = Options::default();
    let mut best = f64::INFINITY;
    let mut files = 0;
    let mut frames = 0;
    for i in 0..3 {
        let out = dir.path().join(format!("export{i}"));
        let t = Instant::now();
        let plan = dataset::plan(&cat, &options).unwrap();
        let outcome = dataset::write(&cat, &plan, &out, false, &mut |_| {}).unwrap();
        best = best.min(t.elapsed().as_secs_f64());
        files = outcome.files;
        frames = plan.clips.iter().map(|c| c.frames.len()).sum::<usize>();
        std::fs::remove_dir_all(&out).unwrap();
    }
    let samples = plan_samples(&cat, &options);
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    println!("facereel export benchmark ({cores} cores, best of 3 runs)");
    println!();
    println!(
        "sample catalog: 3 clips of real footage decoded with the face stage in {decode_s:.1} s"
    );
    println!(
        "export --kind all: {samples} samples ({frames} frames x 2 eye crops + 1 face crop), {files} files with metadata"
    );
    println!(
        "  {best:.2} s = {:.0} samples/s ({:.0} frames/s)",
        samples as f64 / best,
        frames as f64 / best
    );
}

fn plan_samples(cat: &Catalog, options: &Options) -> u64 {
    dataset::plan(cat, options).unwrap().total_files()
}
