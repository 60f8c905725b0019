"""The iris model through one ONNX Runtime version, for comparing versions:
run it with the python of a venv holding `onnxruntime==X` (and numpy), from
the repository root. Prints ms per pair of eyes on one thread: the float
model twice with one crop, the batch model once with two, the int8 model once
with two (best of 5 x 100).

    python3 -m venv /tmp/ort && /tmp/ort/bin/pip install numpy onnxruntime==1.26.0
    /tmp/ort/bin/python benches/iris_ort.py
"""

import time

import numpy as np
import onnxruntime as ort

MODELS = {
    "float, 2 x 1 crop": (".cache/models/iris_landmark.onnx", 1, 2),
    "float batch, 1 x 2 crops": (".cache/models/iris_landmark_batch.onnx", 2, 1),
    "int8 batch, 1 x 2 crops": (".cache/models/iris_landmark_int8.onnx", 2, 1),
}


def main():
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    crops = np.random.default_rng(0).random((2, 3, 64, 64), dtype=np.float32)
    sessions = {k: (ort.InferenceSession(p, opts, providers=["CPUExecutionProvider"]), n, reps)
                for k, (p, n, reps) in MODELS.items()}
    best = {k: float("inf") for k in sessions}
    for _ in range(5):
        # Alternating the models within each round keeps the machine's drift out of the ratios.
        for k, (s, n, reps) in sessions.items():
            x = {"input_1": crops[:n]}
            for _ in range(10):
                s.run(None, x)
            t = time.perf_counter()
            for _ in range(100):
                for _ in range(reps):
                    s.run(None, x)
            best[k] = min(best[k], (time.perf_counter() - t) * 10.0)
    base = best["float, 2 x 1 crop"]
    for k, v in best.items():
        print(f"onnxruntime {ort.__version__}  {k:<26} {v:6.2f} ms a pair  {v / base:5.2f}x")


if __name__ == "__main__":
    main()
