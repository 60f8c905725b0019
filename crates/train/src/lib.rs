//! Training the blink and puff/sneer classifiers (§3.5.1, §3.5.3, §4.2) and
//! the landmarks-to-weights network (§3.4, [`l2w`]) with burn on the CPU, and
//! exporting them to ONNX for ort. Behind the `train` cargo feature.

#![warn(missing_docs)]

mod adam;
mod augment;
mod checkpoint;
pub mod conv;
mod epochs;
pub mod fit;
mod flex;
mod inference;
pub mod l2w;
mod matmul;
pub mod net;
mod norm;
mod norm_pool;
pub mod onnx;
mod onnx_fuse;
mod pool;
mod quantize;
pub mod run;
mod winograd;

/// Keep freed memory in the process for the next training step.
///
/// A training step allocates and frees tens of megabytes of activations,
/// gradients and GEMM columns. glibc hands blocks that large back to the
/// kernel on every free, so each step faulted all of them in again: a fifth
/// of an eye-crop step went to page faults. Raising the mmap and trim
/// thresholds makes freed blocks reusable; the process then keeps its peak
/// footprint (a few hundred megabytes for the full ResNet-18) until it exits.
/// With those two alone a face-crop step still faulted in about 10,000
/// fresh pages (40 MB) as the heaps grew and shrank; a top pad of 64 MB,
/// the most a thread's heap holds, took that to none, with a lower peak
/// footprint.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const LIMIT: libc::c_int = 1 << 30;
        const TOP_PAD: libc::c_int = 64 << 20;
        // SAFETY: mallopt only changes allocator tuning parameters; it is
        // called with valid option names and values.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, LIMIT);
            libc::mallopt(libc::M_TRIM_THRESHOLD, LIMIT);
            libc::mallopt(libc::M_TOP_PAD, TOP_PAD);
        }
    }
}
