"""The iris model's two variants, made from the converted float model:

- iris_landmark_batch.onnx: the same float model taking any number of eye
  crops at once (the batch dimension named N, the two output reshapes keeping
  it), so that both eyes of a frame go in one inference;
- iris_landmark_int8.onnx: that model quantised by ONNX Runtime's static
  quantisation tool (QDQ, int8 weights per channel in the reduced 7-bit range,
  uint8 activations, MinMax calibration; the full 8-bit range saturates the
  uint8 x int8 multiply-add that ONNX Runtime uses on CPUs with AVX2 and no
  VNNI, which moved iris centres by up to 2 px on such a CPU; the last four convolutions, the two output heads and the
  layers that feed them, stay float: quantised, they move the iris centre by
  a third more for no speed) on calibration crops of the sample footage: every 6th frame of
  py-feat's WolfgangLanger_Pexels.mp4 and every 3rd of single_face.mp4, both
  eyes, cut the way facereel cuts them (crates/face/src/iris.rs: a square of 2.3 eye
  widths centred between the corners, turned level, the person's left eye
  mirrored, box-filtered bilinear samples, border replicated), with dlib's
  HOG detector and 68-point model placing the corners.

Usage: iris_variants.py FLOAT_MODEL PREDICTOR OUT_DIR VIDEO...
The calibration crops' SHA-256 and the tool versions go into
OUT_DIR/iris_landmark_int8.json.
"""

import hashlib
import json
import os
import subprocess
import sys
import tempfile

import dlib
import numpy as np
import onnx
import onnxruntime
from onnx import numpy_helper, version_converter
from onnxruntime.quantization import (CalibrationDataReader, QuantFormat,
                                      QuantType, quantize_static)
from onnxruntime.quantization.shape_inference import quant_pre_process

CROP = 64
SCALE = 2.3
EVERY = {"WolfgangLanger_Pexels.mp4": 6, "single_face.mp4": 3}


def batched(model):
    g = model.graph
    for v in list(g.input) + list(g.output):
        v.type.tensor_type.shape.dim[0].dim_param = "N"
    inits = {i.name: i for i in g.initializer}
    reshapes = [n for n in g.node if n.op_type == "Reshape"]
    if len(reshapes) != 2:
        sys.exit(f"expected the 2 output reshapes of the iris model, found {len(reshapes)}")
    for n in reshapes:
        init = inits[n.input[1]]
        target = numpy_helper.to_array(init).copy()
        if list(target) not in ([1, -1], [0, -1]):
            sys.exit(f"unexpected reshape target {list(target)} in the iris model")
        # 0 keeps the input's batch size.
        target[0] = 0
        init.CopyFrom(numpy_helper.from_array(target, init.name))
    # Shapes inside the graph were inferred for one crop.
    del g.value_info[:]
    onnx.checker.check_model(model)
    return model


def frames(path, every):
    probe = json.loads(subprocess.check_output(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries",
         "stream=width,height", "-of", "json", path]))
    w, h = probe["streams"][0]["width"], probe["streams"][0]["height"]
    raw = subprocess.check_output(
        ["ffmpeg", "-v", "error", "-nostdin", "-i", path, "-vf",
         f"select=not(mod(n\\,{every}))", "-fps_mode", "passthrough", "-f", "rawvideo",
         "-pix_fmt", "rgb24", "-"])
    return np.frombuffer(raw, np.uint8).reshape(-1, h, w, 3)


def crop(img, a, b, mirror):
    """One 3x64x64 crop in [0, 1], as fill_crop in crates/face/src/iris.rs makes it."""
    h, w = img.shape[:2]
    dx, dy = b[0] - a[0], b[1] - a[1]
    dist = float(np.hypot(dx, dy))
    if dx < 0:
        dx, dy = -dx, -dy
    centre = ((a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0)
    side = SCALE * dist
    angle = np.arctan2(dy, dx)
    s, c = np.sin(angle), np.cos(angle)
    n = int(min(max(np.ceil(side / CROP), 1), 8))
    sub = (np.arange(CROP)[:, None] + (np.arange(n)[None, :] + 0.5) / n).reshape(-1)
    u = sub / CROP - 0.5
    if mirror:
        u = -u
    v = sub / CROP - 0.5
    px = centre[0] + side * (u[None, :] * c - v[:, None] * s)
    py = centre[1] + side * (u[None, :] * s + v[:, None] * c)
    px = np.clip(px, 0, w - 1)
    py = np.clip(py, 0, h - 1)
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (px - x0)[..., None], (py - y0)[..., None]
    f = img.astype(np.float64)
    top = f[y0, x0] * (1 - fx) + f[y0, x1] * fx
    bot = f[y1, x0] * (1 - fx) + f[y1, x1] * fx
    val = top * (1 - fy) + bot * fy
    val = val.reshape(CROP, n, CROP, n, 3).mean(axis=(1, 3)) / 255.0
    return val.transpose(2, 0, 1).astype(np.float32)


def calibration_crops(predictor_path, videos):
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(predictor_path)
    out = []
    for path in videos:
        every = EVERY[os.path.basename(path)]
        for img in frames(path, every):
            faces = detector(img, 0)
            if not faces:
                continue
            shape = predictor(img, max(faces, key=lambda r: r.area()))
            p = [(shape.part(i).x, shape.part(i).y) for i in range(68)]
            out.append(crop(img, p[36], p[39], False))
            out.append(crop(img, p[42], p[45], True))
    if len(out) < 100:
        sys.exit(f"only {len(out)} calibration crops found in {videos}")
    return np.stack(out)


class Crops(CalibrationDataReader):
    def __init__(self, crops, name):
        self.crops, self.name, self.i = crops, name, 0

    def get_next(self):
        if self.i >= len(self.crops):
            return None
        self.i += 1
        return {self.name: self.crops[self.i - 1: self.i]}


def main():
    float_model, predictor_path, out_dir = sys.argv[1:4]
    videos = sys.argv[4:]
    model = batched(onnx.load(float_model))
    batch_path = os.path.join(out_dir, "iris_landmark_batch.onnx")
    onnx.save(model, batch_path + ".part")
    os.replace(batch_path + ".part", batch_path)

    crops = calibration_crops(predictor_path, videos)
    with tempfile.TemporaryDirectory() as tmp:
        # Per-channel dequantisation needs opset 13.
        v13 = os.path.join(tmp, "v13.onnx")
        onnx.save(version_converter.convert_version(model, 13), v13)
        pre = os.path.join(tmp, "pre.onnx")
        quant_pre_process(v13, pre)
        q = os.path.join(tmp, "int8.onnx")
        convs = [n.name for n in onnx.load(pre).graph.node if n.op_type == "Conv"]
        kept_float = convs[-4:]
        quantize_static(pre, q, Crops(crops, model.graph.input[0].name),
                        quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        reduce_range=True, nodes_to_exclude=kept_float)
        int8 = onnx.load(q)
    meta = {
        "made_from": os.path.basename(float_model),
        "calibration_crops": int(len(crops)),
        "calibration_sha256": hashlib.sha256(crops.tobytes()).hexdigest(),
        "calibration_footage": {os.path.basename(v): f"1 frame in {EVERY[os.path.basename(v)]}"
                                for v in videos},
        "tool": f"onnxruntime {onnxruntime.__version__} quantize_static: QDQ, per-channel int8 "
                "weights in the reduced range, uint8 activations, MinMax",
        "kept_float": kept_float,
    }
    entry = int8.metadata_props.add()
    entry.key, entry.value = "facereel.calibration", json.dumps(meta, sort_keys=True)
    int8_path = os.path.join(out_dir, "iris_landmark_int8.onnx")
    onnx.save(int8, int8_path + ".part")
    os.replace(int8_path + ".part", int8_path)
    with open(os.path.join(out_dir, "iris_landmark_int8.json"), "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)
        f.write("\n")
    print(f"{len(crops)} calibration crops; wrote {batch_path} and {int8_path}")


if __name__ == "__main__":
    main()
