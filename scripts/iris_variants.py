"""The iris model's two variants, made from the converted float model:

- iris_landmark_batch.onnx: the same float model taking any number of eye
  crops at once (the batch dimension named N, the two output reshapes keeping
  it), so that both eyes of a frame go in one inference, with its PRelus and
  its one channel padding written as convolutions (`blocked_layout_friendly`)
  so that ONNX Runtime keeps the whole network in its blocked NCHWc layout;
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
from onnx import helper, numpy_helper, version_converter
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


def blocked_layout_friendly(model):
    """The same function in operators that ONNX Runtime runs in its blocked
    NCHWc layout on x86 CPUs. PRelu and Pad have no blocked kernel there, so
    each of the model's 53 PRelus and its channel Pad cost two layout
    reorders, a fifth of an inference. Instead:

    - PRelu(z) = z + (1 - a) max(-z, 0), per channel: a 1x1 depthwise
      convolution by -1 with the Relu fused into it, a 1x1 depthwise
      convolution by 1 - a, and an Add that fuses into that convolution;
    - a zero Pad of the channels only is a 1x1 convolution by [0; I; 0].

    Outputs move by about 1e-5 of a crop pixel (the rounding of z - (1 - a) z)."""
    g = model.graph
    inits = {i.name: i for i in g.initializer}
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in onnx.shape_inference.infer_shapes(model).graph.value_info}
    nodes = []
    for n in g.node:
        if n.op_type == "PRelu":
            z, out = n.input[0], n.output[0]
            a = numpy_helper.to_array(inits[n.input[1]]).astype(np.float32)
            if a.ndim != 4 or a.shape[0] != 1 or a.shape[2:] != (1, 1):
                sys.exit(f"unexpected PRelu slope shape {a.shape} in the iris model")
            c = a.shape[1]
            neg = numpy_helper.from_array(-np.ones((c, 1, 1, 1), np.float32), f"{n.name}/neg")
            keep = numpy_helper.from_array((1.0 - a).reshape(c, 1, 1, 1), f"{n.name}/keep")
            g.initializer.extend([neg, keep])
            nodes += [
                helper.make_node("Conv", [z, neg.name], [f"{n.name}/-z"], name=f"{n.name}/neg",
                                 group=c, kernel_shape=[1, 1]),
                helper.make_node("Relu", [f"{n.name}/-z"], [f"{n.name}/relu"],
                                 name=f"{n.name}/relu"),
                helper.make_node("Conv", [f"{n.name}/relu", keep.name], [f"{n.name}/scaled"],
                                 name=f"{n.name}/keep", group=c, kernel_shape=[1, 1]),
                helper.make_node("Add", [z, f"{n.name}/scaled"], [out], name=n.name),
            ]
        elif n.op_type == "Pad":
            pads = numpy_helper.to_array(inits[n.input[1]])
            mode = [a.s for a in n.attribute if a.name == "mode"]
            if (len(n.input) > 2 and n.input[2]) or mode not in ([], [b"constant"]) \
                    or len(pads) != 8 or pads[[0, 2, 3, 4, 6, 7]].any():
                sys.exit(f"unexpected Pad {n.name} in the iris model: pads {list(pads)}")
            c = shapes[n.input[0]][1]
            before, after = int(pads[1]), int(pads[5])
            w = np.zeros((before + c + after, c, 1, 1), np.float32)
            w[before + np.arange(c), np.arange(c)] = 1.0
            init = numpy_helper.from_array(w, f"{n.name}/identity")
            g.initializer.append(init)
            nodes.append(helper.make_node("Conv", [n.input[0], init.name], list(n.output),
                                          name=n.name, kernel_shape=[1, 1]))
        else:
            nodes.append(n)
    del g.node[:]
    g.node.extend(nodes)
    used = {i for n in g.node for i in n.input}
    kept = [i for i in g.initializer if i.name in used]
    del g.initializer[:]
    g.initializer.extend(kept)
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
    # The int8 model is quantised from the model with its PRelus: ONNX Runtime's int8
    # convolutions do not run in the blocked layout, so the rewrite gains nothing there.
    fast = blocked_layout_friendly(onnx.ModelProto.FromString(model.SerializeToString()))
    onnx.save(fast, batch_path + ".part")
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
