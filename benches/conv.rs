//! The training convolution layer by layer: `cargo bench --bench conv`.
//!
//! Times `train::conv`'s forward, input gradient and weight gradient on each
//! distinct layer shape of the face-crop ResNet-18 (3x128x128 input, batch
//! 16), and PyTorch's CPU convolutions on the same shapes in the same run
//! (benches/torch_conv.py, in the venv scripts/torch-venv.sh makes; skipped
//! with `FACEREEL_BENCH_NO_TORCH=1`). It says which layers keep face-crop
//! training behind PyTorch; `cargo bench --bench train` gives the whole step.

use facereel::train::conv::{conv2d_forward, conv2d_input_grad, conv2d_weight_grad, ConvGeometry};
use std::collections::HashMap;
use std::time::Instant;

mod common;

const BATCH: usize = 16;

/// `(cin, h, w, cout, kernel, stride, how many in the network)`.
const LAYERS: [(usize, usize, usize, usize, usize, usize, usize); 11] = [
    (3, 128, 128, 64, 7, 2, 1),
    (64, 32, 32, 64, 3, 1, 4),
    (64, 32, 32, 128, 3, 2, 1),
    (128, 16, 16, 128, 3, 1, 3),
    (64, 32, 32, 128, 1, 2, 1),
    (128, 16, 16, 256, 3, 2, 1),
    (256, 8, 8, 256, 3, 1, 3),
    (128, 16, 16, 256, 1, 2, 1),
    (256, 8, 8, 512, 3, 2, 1),
    (512, 4, 4, 512, 3, 1, 3),
    (256, 8, 8, 512, 1, 2, 1),
];

fn best_of_5(mut f: impl FnMut()) -> f64 {
    f();
    (0..5)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::MAX, f64::min)
}

fn key(l: &(usize, usize, usize, usize, usize, usize, usize)) -> String {
    format!("{},{},{},{},{},{}", l.0, l.1, l.2, l.3, l.4, l.5)
}

/// PyTorch's `[forward, input grad, weight grad]` seconds per layer, or why none.
fn torch_times(threads: usize) -> Result<HashMap<String, [f64; 3]>, String> {
    let layers: Vec<String> = LAYERS.iter().map(key).collect();
    let out = common::torch_script("torch_conv.py", &[threads.to_string(), layers.join(";")])?;
    let mut times = HashMap::new();
    for line in out.lines() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
        let t = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        if let Some(layer) = v["layer"].as_str() {
            times.insert(layer.to_string(), [t("fwd"), t("dx"), t("dw")]);
        }
    }
    Ok(times)
}

fn main() {
    // As training does: freed buffers stay with the allocator, so the
    // figures count no fresh pages the training loop would not fault in.
    facereel::train::keep_freed_memory();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    // A fixed pseudo-random fill: the timings do not depend on the values.
    let fill = |len: usize, mul: usize| -> Vec<f32> {
        (0..len)
            .map(|i| ((i * mul) % 1000) as f32 / 1000.0 - 0.5)
            .collect()
    };
    let mut ours = Vec::new();
    for l in &LAYERS {
        let &(cin, h, w, cout, k, stride, _) = l;
        let g = ConvGeometry {
            stride,
            padding: k / 2,
        };
        let (oh, ow) = (
            (h + 2 * g.padding - k) / stride + 1,
            (w + 2 * g.padding - k) / stride + 1,
        );
        let x = fill(BATCH * cin * h * w, 7919);
        let wt = fill(cout * cin * k * k, 104_729);
        let dy = fill(BATCH * cout * oh * ow, 31);
        let (xd, wd) = ([BATCH, cin, h, w], [cout, cin, k, k]);
        let fwd = best_of_5(|| {
            std::hint::black_box(conv2d_forward(&x, xd, &wt, wd, g, true));
        });
        // As in training: with what the forward on the same weights kept.
        let (_, kept) = conv2d_forward(&x, xd, &wt, wd, g, true);
        let dx = best_of_5(|| {
            std::hint::black_box(conv2d_input_grad(&wt, wd, kept.as_ref(), &dy, xd, g));
        });
        let dw = best_of_5(|| {
            std::hint::black_box(conv2d_weight_grad(&x, xd, &dy, wd, g));
        });
        ours.push([fwd, dx, dw]);
    }
    let torch = torch_times(cores);
    println!("facereel training convolution vs PyTorch ({cores} cores; face ResNet-18 layers, batch {BATCH}; ms, best of 5)");
    println!();
    println!(
        "{:<28} {:>22} {:>22} {:>22}",
        "layer (cin x h x w -> cout)", "forward", "input gradient", "weight gradient"
    );
    let mut totals = [[0.0f64; 3]; 2];
    for (l, t) in LAYERS.iter().zip(&ours) {
        let reference = torch.as_ref().ok().and_then(|m| m.get(&key(l)).copied());
        let cell = |i: usize| match reference {
            Some(r) => format!("{:6.2} {:6.2} {:5.2}x", t[i] * 1e3, r[i] * 1e3, r[i] / t[i]),
            None => format!("{:6.2} {:>14}", t[i] * 1e3, "-"),
        };
        println!(
            "{:<28} {:>22} {:>22} {:>22}",
            format!(
                "{}x{}x{} -> {} k{} s{} (x{})",
                l.0, l.1, l.2, l.3, l.4, l.5, l.6
            ),
            cell(0),
            cell(1),
            cell(2)
        );
        for i in 0..3 {
            // Training never asks for the gradient of the image itself.
            if i == 1 && l.0 == 3 {
                continue;
            }
            totals[0][i] += t[i] * l.6 as f64;
            totals[1][i] += reference.map_or(f64::NAN, |r| r[i]) * l.6 as f64;
        }
    }
    let sum = |t: [f64; 3]| t.iter().sum::<f64>();
    println!();
    match &torch {
        Ok(_) => println!(
            "per training step (every layer as often as the network has it; no input gradient for the image): facereel {:.0} ms, PyTorch {:.0} ms, ratio {:.2}x",
            sum(totals[0]) * 1e3,
            sum(totals[1]) * 1e3,
            sum(totals[1]) / sum(totals[0])
        ),
        Err(why) => println!(
            "per training step: facereel {:.0} ms (PyTorch: {why})",
            sum(totals[0]) * 1e3
        ),
    }
    println!("(each cell: facereel ms, PyTorch ms, PyTorch time / facereel time; above 1x facereel is faster)");
}
