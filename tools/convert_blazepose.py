#!/usr/bin/env python3
"""Convert MediaPipe BlazePose's full landmark network and its person detector to ONNX,
check them, and write the reference fixtures the Rust tests compare against.

What it does, in order (each step prints what it found):

1. Gets the PyPI wheel `mediapipe==0.10.21` (Apache-2.0) with `pip download` into
   `--cache`, and reads `mediapipe/modules/pose_landmark/pose_landmark_full.tflite` from
   it (sha256 checked).
2. Reads MediaPipe's own graph configs out of the wheel (they are compiled into
   `mediapipe/python/_framework_bindings*.so` as serialized `CalculatorGraphConfig`s):
   the `ImageToTensorCalculator` of `PoseLandmarkByRoiCpu` (input size, value range,
   border mode) and the `TensorsToPoseLandmarksAndSegmentation` subgraph (output order,
   `TensorsToLandmarksCalculator` options, heatmap refinement, presence threshold). It
   fails if any of them differs from what `crates/avatargen/src/keypoints/blazepose.rs`
   implements, so the Rust code's constants are checked facts, not guesses.
3. Converts the `.tflite` with `tf2onnx` (opset 17), names the outputs as the model card
   does (`ld_3d`, `output_poseflag`, `output_segmentation`, `output_heatmap`, `world_3d`)
   and stores every weight as float16 followed by a `Cast` to float32. The originals are
   float16, so this is exact (checked per tensor) and the arithmetic stays float32.
   Internal names are renumbered in graph order, so the file is the same on every run.
4. Runs the ONNX (onnxruntime) and the original (TFLite interpreter) on a few inputs and
   fails unless the landmarks agree to `--tolerance-px` (0.01 px).
5. Writes `reference.json`: for `--reference-image` and two square regions (the whole
   image, and one partly outside it), the crop computed here in numpy (bilinear, edge
   pixels replicated, as MediaPipe's `BORDER_REPLICATE`), the TFLite outputs, and the
   landmarks decoded and mapped back to image pixels as MediaPipe's graph does. The crop
   and decoding are written independently of the Rust code, which the tests check
   against.
6. The person detector (`mediapipe/modules/pose_detection/pose_detection.tflite`): reads
   the options of MediaPipe's PoseDetectionCpu, PoseDetectionToRoi and PoseLandmarksToRoi
   graphs and fails if they differ from what `keypoints/detector.rs` and `person.rs`
   implement; densifies its sparse (DENSIFY) weights, converts it as in 3, checks
   onnxruntime against TFLite on the raw outputs, and writes `reference_detection.json`:
   the TFLite outputs and the whole person pipeline (detection, crops, landmarks, world
   landmarks, mask) in numpy, on the reference image, on it pasted onto a larger canvas,
   and on a blank canvas.
7. Writes `LICENSE-mediapipe.txt` (notice + the wheel's Apache-2.0 text) next to the ONNX.

Run from the repository root (see tools/README.md):

    .venv-tools/bin/python tools/convert_blazepose.py
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import struct
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

MEDIAPIPE_VERSION = "0.10.21"
# The wheel for one fixed platform, so every run reads the same bytes (the .tflite inside
# is the same in every platform's wheel, but the graph-config bytes live in a native
# library).
WHEEL_PLATFORM = "manylinux_2_28_x86_64"
WHEEL_PYTHON = "3.11"
TFLITE_IN_WHEEL = "mediapipe/modules/pose_landmark/pose_landmark_full.tflite"
TFLITE_SHA256 = "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f"
LICENSE_IN_WHEEL = f"mediapipe-{MEDIAPIPE_VERSION}.dist-info/LICENSE"
MODEL_CARD = "https://storage.googleapis.com/mediapipe-assets/Model%20Card%20BlazePose%20GHUM%203D.pdf"

INPUT_SIZE = 256
NUM_LANDMARKS = 39
BODY_LANDMARKS = 33
HEATMAP_SIZE = 64
# Names from the model card, in the model's output order.
OUTPUT_NAMES = ["ld_3d", "output_poseflag", "output_segmentation", "output_heatmap", "world_3d"]
OUTPUT_SHAPES = [[1, 195], [1, 1], [1, 256, 256, 1], [1, 64, 64, 39], [1, 117]]
OPSET = 17

# What MediaPipe's graph does; step 2 checks each against the wheel.
EXPECTED_GRAPH = {
    "input_width": 256,
    "input_height": 256,
    "keep_aspect_ratio": True,
    "float_range": (0.0, 1.0),
    "border_mode": "replicate",
    "split_order": ["landmark_tensor", "pose_flag_tensor", "segmentation_tensor", "heatmap_tensor",
                    "world_landmark_tensor"],
    "num_landmarks": 39,
    "landmark_input_width": 256,
    "landmark_input_height": 256,
    "visibility_activation": "sigmoid",
    "presence_activation": "sigmoid",
    "refine_kernel_size": 7,
    "refine_min_confidence": 0.5,
    "pose_presence_threshold": 0.5,
    "body_landmarks": 33,
}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# ---------------------------------------------------------------------------------------
# 1. The wheel


def wheel_path(cache: Path) -> Path:
    """The pinned wheel in `cache`, downloaded with pip if it is not there yet."""
    pattern = f"mediapipe-{MEDIAPIPE_VERSION}-*{WHEEL_PLATFORM}*.whl"
    found = sorted(cache.glob(pattern))
    if not found:
        cache.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
               "--python-version", WHEEL_PYTHON, "--platform", WHEEL_PLATFORM,
               f"mediapipe=={MEDIAPIPE_VERSION}", "-d", str(cache)]
        print("+", " ".join(cmd))
        subprocess.run(cmd, check=True)
        found = sorted(cache.glob(pattern))
    if not found:
        sys.exit(f"pip download left no {pattern} in {cache}")
    return found[0]


def read_wheel(wheel: Path) -> tuple[bytes, bytes, str]:
    """The landmark model, the native library holding the graph configs, the licence."""
    with zipfile.ZipFile(wheel) as z:
        tflite = z.read(TFLITE_IN_WHEEL)
        libs = [n for n in z.namelist() if n.startswith("mediapipe/python/_framework_bindings")]
        if len(libs) != 1:
            sys.exit(f"{wheel}: expected one _framework_bindings library, found {libs}")
        library = z.read(libs[0])
        licence = z.read(LICENSE_IN_WHEEL).decode("utf-8")
    digest = sha256(tflite)
    if digest != TFLITE_SHA256:
        sys.exit(f"{wheel}:{TFLITE_IN_WHEEL} has sha256 {digest}, expected {TFLITE_SHA256}")
    return tflite, library, licence


# ---------------------------------------------------------------------------------------
# 2. MediaPipe's graph configs, read from the wheel


def varint(buf: bytes, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7


def fields(buf: bytes) -> list[tuple[int, object]]:
    """Decode one protobuf message into (field number, value) pairs: ints for varints,
    bytes for length-delimited fields, floats for fixed32 (every fixed32 in these options
    is a float), raw bytes for fixed64."""
    out, pos = [], 0
    while pos < len(buf):
        key, pos = varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 2:
            length, pos = varint(buf, pos)
            value, pos = buf[pos:pos + length], pos + length
        elif wire == 5:
            value, pos = struct.unpack("<f", buf[pos:pos + 4])[0], pos + 4
        else:
            raise ValueError(f"wire type {wire} at byte {pos}")
        out.append((number, value))
    return out


def field(message: list, number: int, default=None):
    values = [v for n, v in message if n == number]
    return values[0] if values else default


def embedded_graph(library: bytes, graph_type: str) -> list:
    """The nodes of the subgraph registered as `graph_type`: MediaPipe stores each one as a
    serialized CalculatorGraphConfig right after the C++ type name of its registration and
    ending with its `type` field (field 20)."""
    start_marker = f"N9mediapipe{len(graph_type)}{graph_type}E\0".encode()
    end_marker = b"\xa2\x01" + bytes([len(graph_type)]) + graph_type.encode()
    start = library.find(start_marker)
    if start < 0:
        sys.exit(f"graph {graph_type} not found in the wheel's library")
    start += len(start_marker)
    end = library.find(end_marker, start)
    config = library[start:end + len(end_marker)].lstrip(b"\0")
    graph = fields(config)
    if field(graph, 20) != graph_type.encode():
        sys.exit(f"graph {graph_type}: could not decode its config")
    nodes = []
    for number, node in graph:
        if number != 1:
            continue
        node = fields(node)
        options = fields(field(node, 7, b""))
        nodes.append({
            "calculator": field(node, 2).decode(),
            "inputs": [v.decode() for n, v in node if n == 3],
            "outputs": [v.decode() for n, v in node if n == 4],
            # A node's CalculatorOptions holds one extension: that calculator's options.
            "options": fields(options[0][1]) if options else [],
        })
    return nodes


def node(nodes: list, calculator: str, output: str | None = None) -> dict:
    found = [n for n in nodes if n["calculator"] == calculator and (output is None or output in n["outputs"])]
    if len(found) != 1:
        sys.exit(f"expected one {calculator} node (output {output}), found {len(found)}")
    return found[0]


def graph_facts(library: bytes) -> dict:
    """The preprocessing and decoding facts, from MediaPipe 0.10.21's own configs (field
    numbers from image_to_tensor_calculator.proto, tensors_to_landmarks_calculator.proto,
    refine_landmarks_from_heatmap_calculator.proto, thresholding_calculator.proto,
    split_vector_calculator.proto)."""
    by_roi = embedded_graph(library, "PoseLandmarkByRoiCpu")
    to_tensor = node(by_roi, "ImageToTensorCalculator")["options"]
    float_range = fields(field(to_tensor, 4, b""))
    border = {0: "replicate", 1: "zero", 2: "replicate"}[field(to_tensor, 6, 0)]  # UNSPECIFIED = replicate

    decode = embedded_graph(library, "TensorsToPoseLandmarksAndSegmentation")
    split = node(decode, "SplitTensorVectorCalculator")
    landmarks = node(decode, "TensorsToLandmarksCalculator", "NORM_LANDMARKS:raw_landmarks")["options"]
    refine = node(decode, "RefineLandmarksFromHeatmapCalculator")["options"]
    threshold = node(decode, "ThresholdingCalculator")["options"]
    body_split = fields(node(decode, "SplitNormalizedLandmarkListCalculator")["options"][0][1])
    activation = {0: "none", 1: "sigmoid"}
    threshold_value = struct.unpack("<d", field(threshold, 1))[0]
    return {
        "input_width": field(to_tensor, 1),
        "input_height": field(to_tensor, 2),
        "keep_aspect_ratio": bool(field(to_tensor, 3, 0)),
        "float_range": (field(float_range, 1, 0.0), field(float_range, 2, 0.0)),
        "border_mode": border,
        "split_order": split["outputs"],
        "num_landmarks": field(landmarks, 1),
        "landmark_input_width": field(landmarks, 2),
        "landmark_input_height": field(landmarks, 3),
        "visibility_activation": activation[field(landmarks, 7, 0)],
        "presence_activation": activation[field(landmarks, 8, 0)],
        "refine_kernel_size": field(refine, 1, 9),
        "refine_min_confidence": field(refine, 2, 0.5),
        "pose_presence_threshold": threshold_value,
        # The first range of the split: landmarks [begin, end) are the body.
        "body_landmarks": field(body_split, 2) - field(body_split, 1, 0),
    }


def check_graph(facts: dict) -> None:
    for key, expected in EXPECTED_GRAPH.items():
        got = facts[key]
        if isinstance(expected, tuple):
            got = tuple(got)
        ok = got == expected if not isinstance(expected, float) else abs(got - expected) < 1e-6
        print(f"  {key:24} {got}")
        if not ok:
            sys.exit(f"MediaPipe's graph has {key} = {got}, blazepose.rs assumes {expected}")


# ---------------------------------------------------------------------------------------
# 3. Conversion


def convert(tflite_path: Path, weights: str, output_names: list[str], output_shapes: list[list[int]],
            description: str):
    """`tflite_path` as ONNX with the outputs named `output_names` (in the model's order,
    their shapes checked), canonical internal names and, for `weights == "float16"`,
    every float32 constant that float16 holds exactly stored as float16 plus a Cast."""
    import onnx
    import tf2onnx
    from onnx import helper, numpy_helper

    model, _ = tf2onnx.convert.from_tflite(str(tflite_path), opset=OPSET)
    graph = model.graph
    if len(graph.output) != len(output_names):
        sys.exit(f"the converted model has {len(graph.output)} outputs, expected {len(output_names)}")
    shapes = [[d.dim_value for d in o.type.tensor_type.shape.dim] for o in graph.output]
    if shapes != output_shapes:
        sys.exit(f"the converted model's outputs have shapes {shapes}, expected {output_shapes}")
    rename = {o.name: new for o, new in zip(graph.output, output_names)}
    for n in graph.node:
        n.input[:] = [rename.get(i, i) for i in n.input]
        n.output[:] = [rename.get(o, o) for o in n.output]
    for o in graph.output:
        o.name = rename[o.name]
    canonical_names(graph)

    if weights == "float16":
        stored, kept = 0, 0
        new_inits, casts = [], []
        for init in graph.initializer:
            array = numpy_helper.to_array(init)
            half = array.astype(np.float16)
            if array.dtype != np.float32 or not np.array_equal(half.astype(np.float32), array):
                new_inits.append(init)
                kept += array.dtype == np.float32
                continue
            name = init.name
            new_inits.append(numpy_helper.from_array(half, name + "_f16"))
            casts.append(helper.make_node("Cast", [name + "_f16"], [name], to=onnx.TensorProto.FLOAT,
                                          name=name + "_to_f32"))
            stored += 1
        del graph.initializer[:]
        graph.initializer.extend(new_inits)
        nodes = casts + list(graph.node)
        del graph.node[:]
        graph.node.extend(nodes)
        print(f"  {stored} weight tensors stored as float16 (exact), {kept} float32 tensors kept")
    model.doc_string = description
    onnx.checker.check_model(model)
    return model


def canonical_names(graph) -> None:
    """Renames every node and every tensor but the graph's inputs and outputs by the order
    the nodes use them (`c<i>` constants, `t<i>` intermediate values, `<op>_<i>` nodes)
    and sorts the constants in that order. tf2onnx numbers the names it makes from run to
    run differently (its node order is stable); this makes the file the same every run."""
    keep = {v.name for v in graph.input} | {v.name for v in graph.output}
    constants = {init.name for init in graph.initializer}
    names: dict[str, str] = {}

    def canonical(name: str) -> str:
        if not name or name in keep:
            return name
        if name not in names:
            prefix = "c" if name in constants else "t"
            names[name] = f"{prefix}{sum(v.startswith(prefix) for v in names.values())}"
        return names[name]

    for i, n in enumerate(graph.node):
        n.input[:] = [canonical(x) for x in n.input]
        n.output[:] = [canonical(x) for x in n.output]
        n.name = f"{n.op_type}_{i}"
    for init in graph.initializer:
        init.name = canonical(init.name)
    for info in graph.value_info:
        info.name = canonical(info.name)
    ordered = sorted(graph.initializer, key=lambda init: int(init.name[1:]) if init.name[1:].isdigit() else -1)
    copies = [type(init)() for init in ordered]
    for copy, init in zip(copies, ordered):
        copy.CopyFrom(init)
    del graph.initializer[:]
    graph.initializer.extend(copies)


# ---------------------------------------------------------------------------------------
# 4. Checks against the original


def tflite_outputs(interpreter, tensor: np.ndarray) -> list[np.ndarray]:
    interpreter.set_tensor(interpreter.get_input_details()[0]["index"], tensor[None].astype(np.float32))
    interpreter.invoke()
    return [interpreter.get_tensor(d["index"]).copy() for d in interpreter.get_output_details()]


def compare(interpreter, session, inputs: dict, tolerance_px: float) -> None:
    worst = 0.0
    for name, tensor in inputs.items():
        ref = tflite_outputs(interpreter, tensor)
        got = session.run(None, {session.get_inputs()[0].name: tensor[None].astype(np.float32)})
        xy_ref = ref[0].reshape(NUM_LANDMARKS, 5)[:, :2]
        xy_got = got[0].reshape(NUM_LANDMARKS, 5)[:, :2]
        px = float(np.abs(xy_ref - xy_got).max())
        others = ", ".join(f"{OUTPUT_NAMES[i]} {float(np.abs(ref[i] - got[i]).max()):.2e}" for i in range(1, 5))
        print(f"  {name:28} landmarks {px:.2e} px; max |diff| {others}; pose flag {float(ref[1].ravel()[0]):.3f}")
        worst = max(worst, px)
    if worst > tolerance_px:
        sys.exit(f"ONNX and TFLite landmarks differ by {worst} px (> {tolerance_px})")


# ---------------------------------------------------------------------------------------
# 5. The fixture: crop, decode and map back, written apart from the Rust code


def crop(image: np.ndarray, cx: float, cy: float, side: float) -> np.ndarray:
    """The network input for a square region: pixel i of the image spans [i, i+1), output
    pixel j samples the region at its centre, bilinear, edge pixels replicated outside the
    image, values / 255."""
    height, width, _ = image.shape
    step = side / INPUT_SIZE
    centres = (np.arange(INPUT_SIZE, dtype=np.float64) + 0.5) * step
    xs = cx - side / 2 + centres - 0.5  # continuous → index space (centres at integers)
    ys = cy - side / 2 + centres - 0.5
    x0, y0 = np.floor(xs), np.floor(ys)
    fx, fy = (xs - x0)[None, :, None], (ys - y0)[:, None, None]
    xa, xb = np.clip(x0, 0, width - 1).astype(int), np.clip(x0 + 1, 0, width - 1).astype(int)
    ya, yb = np.clip(y0, 0, height - 1).astype(int), np.clip(y0 + 1, 0, height - 1).astype(int)
    img = image.astype(np.float64)
    top = img[ya][:, xa] * (1 - fx) + img[ya][:, xb] * fx
    bottom = img[yb][:, xa] * (1 - fx) + img[yb][:, xb] * fx
    return ((top * (1 - fy) + bottom * fy) / 255.0).astype(np.float32)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def refine_from_heatmap(xy_norm: np.ndarray, heatmap: np.ndarray, kernel: int, min_confidence: float) -> np.ndarray:
    """MediaPipe's RefineLandmarksFromHeatmapCalculator (refine_landmarks_from_heatmap_
    calculator.cc): per landmark, the sigmoid-weighted mean of the heatmap cell indices in
    a kernel around the cell the landmark falls in, if the kernel's maximum reaches
    `min_confidence`. Coordinates are normalised (cell index / 64)."""
    size_h, size_w, channels = heatmap.shape
    out = xy_norm.astype(np.float32).copy()
    offset = (kernel - 1) // 2
    for k in range(channels):
        col, row = int(np.float32(out[k, 0]) * size_w), int(np.float32(out[k, 1]) * size_h)  # C++ truncation
        if col < 0 or col >= size_w or row < 0 or row >= size_h:
            continue
        c0, c1 = max(0, col - offset), min(size_w, col + offset + 1)
        r0, r1 = max(0, row - offset), min(size_h, row + offset + 1)
        conf = sigmoid(heatmap[r0:r1, c0:c1, k].astype(np.float32))
        total = conf.sum(dtype=np.float32)
        if conf.max() >= min_confidence and total > 0:
            cols, rows = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
            out[k, 0] = (conf * cols).sum(dtype=np.float32) / size_w / total
            out[k, 1] = (conf * rows).sum(dtype=np.float32) / size_h / total
    return out


def decode(outputs: list[np.ndarray], cx: float, cy: float, side: float, facts: dict) -> dict:
    """Landmarks in image pixels, as MediaPipe's TensorsToPoseLandmarksAndSegmentation and
    PoseLandmarksAndSegmentationInverseProjection produce them for an unrotated square ROI."""
    raw = outputs[0].reshape(NUM_LANDMARKS, 5)
    xy = raw[:, :2] / np.array([facts["landmark_input_width"], facts["landmark_input_height"]], np.float32)
    xy = refine_from_heatmap(xy, outputs[3][0], facts["refine_kernel_size"], facts["refine_min_confidence"])
    x_px = cx + (xy[:, 0].astype(np.float64) - 0.5) * side
    y_px = cy + (xy[:, 1].astype(np.float64) - 0.5) * side
    body = facts["body_landmarks"]
    return {
        "points": [[float(x_px[k]), float(y_px[k]), float(sigmoid(raw[k, 3])), float(sigmoid(raw[k, 4]))]
                   for k in range(body)],
        "pose_score": float(outputs[1].ravel()[0]),
    }


def fixture(image_path: Path, interpreter, facts: dict) -> dict:
    from PIL import Image

    image = np.asarray(Image.open(image_path).convert("RGB"))
    height, width, _ = image.shape
    regions = [
        {"name": "whole image", "cx": width / 2, "cy": height / 2, "side": float(max(width, height))},
        # Off centre, larger than the image: resampling, and replicated edges on two sides.
        {"name": "partly outside", "cx": 0.55 * width + 0.3, "cy": 0.45 * height - 0.7, "side": 1.3 * max(width, height)},
    ]
    cases = []
    for region in regions:
        tensor = crop(image, region["cx"], region["cy"], region["side"])
        outputs = tflite_outputs(interpreter, tensor)
        cases.append({
            "region": region,
            "input_sum": float(tensor.astype(np.float64).sum()),
            "ld_3d": [float(v) for v in outputs[0].ravel()],
            "world_3d": [float(v) for v in outputs[4].ravel()],
            # The mask logits at every 8th pixel from (4, 4), rows then columns (32 × 32),
            # and the sum of the whole mask after the sigmoid.
            "segmentation_samples": [float(v) for v in outputs[2][0, 4::8, 4::8, 0].ravel()],
            "segmentation_sigmoid_sum": float(sigmoid(outputs[2].astype(np.float64)).sum()),
            **decode(outputs, region["cx"], region["cy"], region["side"], facts),
        })
    return {
        "about": "TFLite (MediaPipe's original pose_landmark_full.tflite) on reference.png; written by tools/convert_blazepose.py",
        "mediapipe": MEDIAPIPE_VERSION,
        "tflite_sha256": TFLITE_SHA256,
        "image": image_path.name,
        "image_sha256": sha256(image_path.read_bytes()),
        "point_layout": "x_px, y_px, visibility, presence",
        "cases": cases,
    }


# ---------------------------------------------------------------------------------------
# 6. The person detector (pose_detection.tflite) and the whole "find the person" pipeline


DETECTOR_IN_WHEEL = "mediapipe/modules/pose_detection/pose_detection.tflite"
DETECTOR_SHA256 = "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c"
DETECTOR_INPUT_SIZE = 224
# Our names (the .tflite calls them Identity, Identity_1): per anchor 12 box and keypoint
# offsets, and one score logit.
DETECTOR_OUTPUT_NAMES = ["regressors", "classificators"]
DETECTOR_OUTPUT_SHAPES = [[1, 2254, 12], [1, 2254, 1]]

# What MediaPipe's PoseDetectionCpu, PoseDetectionToRoi and PoseLandmarksToRoi graphs do,
# as crates/avatargen/src/keypoints/detector.rs and person.rs implement it; checked
# against the wheel by check_graph.
EXPECTED_DETECTOR_GRAPH = {
    "input_width": 224,
    "input_height": 224,
    "keep_aspect_ratio": True,
    "float_range": (-1.0, 1.0),
    "border_mode": "zero",
    "anchor_input_width": 224,
    "anchor_input_height": 224,
    "anchor_num_layers": 5,
    "anchor_strides": [8, 16, 32, 32, 32],
    "anchor_offset_x": 0.5,
    "anchor_offset_y": 0.5,
    "anchor_aspect_ratios": [1.0],
    "anchor_interpolated_scale_aspect_ratio": 1.0,
    "anchor_reduce_boxes_in_lowest_layer": False,
    "anchor_fixed_size": True,
    "num_classes": 1,
    "num_boxes": 2254,
    "num_coords": 12,
    "box_coord_offset": 0,
    "keypoint_coord_offset": 4,
    "num_keypoints": 4,
    "num_values_per_keypoint": 2,
    "reverse_output_order": True,
    "apply_exponential_on_box_size": False,
    "x_scale": 224.0,
    "y_scale": 224.0,
    "w_scale": 224.0,
    "h_scale": 224.0,
    "sigmoid_score": True,
    "score_clipping_thresh": 100.0,
    "min_score_thresh": 0.5,
    "nms_algorithm": "weighted",
    "nms_overlap_type": "intersection_over_union",
    "nms_min_suppression_threshold": 0.3,
    "nms_max_num_detections": -1,
    "detections_used": (0, 1),
    "detection_roi_start_keypoint": 0,
    "detection_roi_end_keypoint": 1,
    "detection_roi_target_angle_degrees": 90.0,
    "detection_roi_scale": (1.25, 1.25),
    "detection_roi_square_long": True,
    "landmarks_roi_start_keypoint": 0,
    "landmarks_roi_end_keypoint": 1,
    "landmarks_roi_target_angle_degrees": 90.0,
    "landmarks_roi_scale": (1.25, 1.25),
    "landmarks_roi_square_long": True,
    "auxiliary_landmarks": (33, 35),
    "segmentation_activation": "sigmoid",
    "mask_projection_border": "zero",
}


def read_detector(wheel: Path) -> bytes:
    with zipfile.ZipFile(wheel) as z:
        tflite = z.read(DETECTOR_IN_WHEEL)
    digest = sha256(tflite)
    if digest != DETECTOR_SHA256:
        sys.exit(f"{wheel}:{DETECTOR_IN_WHEEL} has sha256 {digest}, expected {DETECTOR_SHA256}")
    return tflite


def detector_graph_facts(library: bytes) -> dict:
    """The detector's preprocessing and decoding and the two crop-from-points steps, from
    MediaPipe 0.10.21's configs (field numbers from image_to_tensor_calculator.proto,
    ssd_anchors_calculator.proto, tensors_to_detections_calculator.proto,
    non_max_suppression_calculator.proto, detections_to_rects_calculator.proto,
    rect_transformation_calculator.proto, split_vector_calculator.proto,
    tensors_to_segmentation_calculator.proto, warp_affine_calculator.proto)."""
    detection = embedded_graph(library, "PoseDetectionCpu")
    to_tensor = node(detection, "ImageToTensorCalculator")["options"]
    float_range = fields(field(to_tensor, 4, b""))
    anchors = node(detection, "SsdAnchorsCalculator")["options"]
    decode = node(detection, "TensorsToDetectionsCalculator")["options"]
    nms = node(detection, "NonMaxSuppressionCalculator")["options"]

    landmark = embedded_graph(library, "PoseLandmarkCpu")
    used = fields(field(node(landmark, "SplitDetectionVectorCalculator")["options"], 1))

    def alignment(graph: str, prefix: str) -> dict:
        nodes = embedded_graph(library, graph)
        align = node(nodes, "AlignmentPointsRectsCalculator")["options"]
        transform = node(nodes, "RectTransformationCalculator")["options"]
        return {
            f"{prefix}_start_keypoint": field(align, 1, 0),
            f"{prefix}_end_keypoint": field(align, 2, 0),
            f"{prefix}_target_angle_degrees": field(align, 4, 0.0),
            f"{prefix}_scale": (field(transform, 1, 1.0), field(transform, 2, 1.0)),
            f"{prefix}_square_long": bool(field(transform, 7, 0)),
        }

    splits = embedded_graph(library, "TensorsToPoseLandmarksAndSegmentation")
    auxiliary = [v for n, v in node(splits, "SplitNormalizedLandmarkListCalculator")["options"] if n == 1][1]
    auxiliary = fields(auxiliary)
    segmentation = node(splits, "TensorsToSegmentationCalculator")["options"]
    projection = embedded_graph(library, "PoseLandmarksAndSegmentationInverseProjection")
    warp = node(projection, "WarpAffineCalculator")["options"]
    border = {0: "replicate", 1: "zero", 2: "replicate"}
    return {
        "input_width": field(to_tensor, 1),
        "input_height": field(to_tensor, 2),
        "keep_aspect_ratio": bool(field(to_tensor, 3, 0)),
        "float_range": (field(float_range, 1, 0.0), field(float_range, 2, 0.0)),
        "border_mode": border[field(to_tensor, 6, 0)],
        "anchor_input_width": field(anchors, 1),
        "anchor_input_height": field(anchors, 2),
        "anchor_num_layers": field(anchors, 7),
        "anchor_strides": [v for n, v in anchors if n == 10],
        "anchor_offset_x": field(anchors, 5, 0.5),
        "anchor_offset_y": field(anchors, 6, 0.5),
        "anchor_aspect_ratios": [v for n, v in anchors if n == 11],
        "anchor_interpolated_scale_aspect_ratio": field(anchors, 13, 1.0),
        "anchor_reduce_boxes_in_lowest_layer": bool(field(anchors, 12, 0)),
        "anchor_fixed_size": bool(field(anchors, 14, 0)),
        "num_classes": field(decode, 1),
        "num_boxes": field(decode, 2),
        "num_coords": field(decode, 3),
        "box_coord_offset": field(decode, 12, 0),
        "keypoint_coord_offset": field(decode, 9),
        "num_keypoints": field(decode, 10, 0),
        "num_values_per_keypoint": field(decode, 11, 2),
        "reverse_output_order": bool(field(decode, 14, 0)),
        "apply_exponential_on_box_size": bool(field(decode, 13, 0)),
        "x_scale": field(decode, 4, 0.0),
        "y_scale": field(decode, 5, 0.0),
        "w_scale": field(decode, 6, 0.0),
        "h_scale": field(decode, 7, 0.0),
        "sigmoid_score": bool(field(decode, 15, 0)),
        "score_clipping_thresh": field(decode, 16, 0.0),
        "min_score_thresh": field(decode, 19, 0.0),
        "nms_algorithm": {0: "default", 1: "weighted"}[field(nms, 7, 0)],
        "nms_overlap_type": {1: "jaccard", 2: "modified_jaccard", 3: "intersection_over_union"}[field(nms, 4, 1)],
        "nms_min_suppression_threshold": field(nms, 3, 1.0),
        "nms_max_num_detections": field(nms, 2, -1),
        "detections_used": (field(used, 1, 0), field(used, 2, 0)),
        **alignment("PoseDetectionToRoi", "detection_roi"),
        **alignment("PoseLandmarksToRoi", "landmarks_roi"),
        "auxiliary_landmarks": (field(auxiliary, 1, 0), field(auxiliary, 2, 0)),
        "segmentation_activation": {0: "none", 1: "sigmoid", 2: "softmax"}[field(segmentation, 2, 0)],
        "mask_projection_border": border[field(warp, 1, 0)],
    }


def check_facts(facts: dict, expected_facts: dict, rust_file: str) -> None:
    for key, expected in expected_facts.items():
        got = facts[key]
        if isinstance(expected, tuple):
            got = tuple(got)
        if isinstance(expected, float):
            ok = abs(got - expected) < 1e-6
        elif isinstance(expected, tuple) and expected and isinstance(expected[0], float):
            ok = len(got) == len(expected) and all(abs(a - b) < 1e-6 for a, b in zip(got, expected))
        else:
            ok = got == expected
        print(f"  {key:40} {got}")
        if not ok:
            sys.exit(f"MediaPipe's graph has {key} = {got}, {rust_file} assumes {expected}")


def densify(tflite: bytes) -> bytes:
    """The detector with its sparse (DENSIFY) weights made plain constants: tf2onnx cannot
    read the sparse format. The TFLite interpreter evaluates every DENSIFY op once (its
    input is a constant, so the result is one fixed tensor); each result is written back
    as the constant buffer of the DENSIFY's output tensor and the op removed. The float16
    values themselves are untouched."""
    import tensorflow as tf
    from tensorflow.lite.python import schema_py_generated as schema
    from tensorflow.lite.tools import flatbuffer_utils

    model = flatbuffer_utils.read_model_from_bytearray(bytearray(tflite))
    if len(model.subgraphs) != 1:
        sys.exit(f"{DETECTOR_IN_WHEEL}: expected one subgraph, found {len(model.subgraphs)}")
    graph = model.subgraphs[0]
    densify_code = schema.BuiltinOperator.DENSIFY
    is_densify = [max(model.operatorCodes[op.opcodeIndex].builtinCode,
                      model.operatorCodes[op.opcodeIndex].deprecatedBuiltinCode) == densify_code
                  for op in graph.operators]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "detector.tflite"
        path.write_bytes(tflite)
        # Without the default XNNPACK delegate: it takes over DENSIFY + DEQUANTIZE + CONV
        # and never writes the dense tensors where get_tensor reads them.
        interpreter = tf.lite.Interpreter(
            model_path=str(path), num_threads=1, experimental_preserve_all_tensors=True,
            experimental_op_resolver_type=tf.lite.experimental.OpResolverType.BUILTIN_WITHOUT_DEFAULT_DELEGATES)
        interpreter.allocate_tensors()
        interpreter.set_tensor(interpreter.get_input_details()[0]["index"],
                               np.zeros([1, DETECTOR_INPUT_SIZE, DETECTOR_INPUT_SIZE, 3], np.float32))
        interpreter.invoke()
        kept = []
        for op, sparse in zip(graph.operators, is_densify):
            if not sparse:
                kept.append(op)
                continue
            (source,), (target,) = op.inputs, op.outputs
            if graph.tensors[source].sparsity is None or model.buffers[graph.tensors[source].buffer].data is None:
                sys.exit(f"{DETECTOR_IN_WHEEL}: a DENSIFY op's input is not a sparse constant")
            dense = interpreter.get_tensor(target)
            expected = tuple(int(d) for d in graph.tensors[target].shape)
            if dense.shape != expected or dense.dtype != np.float16:
                sys.exit(f"{DETECTOR_IN_WHEEL}: DENSIFY gave {dense.dtype}{dense.shape}, expected float16{expected}")
            buffer = schema.BufferT()
            buffer.data = np.frombuffer(np.ascontiguousarray(dense).tobytes(), np.uint8)
            model.buffers.append(buffer)
            graph.tensors[target].buffer = len(model.buffers) - 1
            # The sparse original is now read by nothing; drop its data (buffer 0 is the
            # empty one by convention), or tf2onnx still tries to read it.
            graph.tensors[source].buffer = 0
            graph.tensors[source].sparsity = None
        graph.operators = kept
    if model.buffers[0].data is not None and len(model.buffers[0].data):
        sys.exit(f"{DETECTOR_IN_WHEEL}: buffer 0 is not the empty buffer")
    print(f"  {sum(is_densify)} DENSIFY ops evaluated and replaced by their float16 results")
    return bytes(flatbuffer_utils.convert_object_to_bytearray(model))


# The numpy reference of MediaPipe's calculators, written from their C++ sources apart from
# the Rust code (which the tests compare with it).


def detector_input(image: np.ndarray) -> tuple[np.ndarray, dict]:
    """ImageToTensorCalculator with keep_aspect_ratio, 224², range [-1, 1], BORDER_ZERO:
    the square of side max(W, H) centred on the image, sampled at pixel centres,
    bilinear, pixels outside the image black (0, so -1 after scaling)."""
    height, width, _ = image.shape
    side = float(max(width, height))
    region = {"cx": width / 2, "cy": height / 2, "side": side}
    step = side / DETECTOR_INPUT_SIZE
    centres = (np.arange(DETECTOR_INPUT_SIZE, dtype=np.float64) + 0.5) * step
    xs = width / 2 - side / 2 + centres - 0.5
    ys = height / 2 - side / 2 + centres - 0.5
    padded = np.zeros((height + 2, width + 2, 3), np.float64)  # one black pixel all round
    padded[1:-1, 1:-1] = image
    x0, y0 = np.floor(xs), np.floor(ys)
    fx, fy = (xs - x0)[None, :, None], (ys - y0)[:, None, None]
    # Index in `padded` (shifted by 1); beyond the black ring everything is black too.
    xa, xb = np.clip(x0 + 1, 0, width + 1).astype(int), np.clip(x0 + 2, 0, width + 1).astype(int)
    ya, yb = np.clip(y0 + 1, 0, height + 1).astype(int), np.clip(y0 + 2, 0, height + 1).astype(int)
    top = padded[ya][:, xa] * (1 - fx) + padded[ya][:, xb] * fx
    bottom = padded[yb][:, xa] * (1 - fx) + padded[yb][:, xb] * fx
    tensor = (top * (1 - fy) + bottom * fy) / 255.0 * 2.0 - 1.0
    return tensor.astype(np.float32), region


def ssd_anchors(facts: dict) -> np.ndarray:
    """SsdAnchorsCalculator: (x_center, y_center) per anchor, normalised; layers of equal
    stride are merged, each contributing one anchor per aspect ratio plus one for the
    interpolated scale, per cell. Width and height are 1 (fixed_anchor_size)."""
    strides = facts["anchor_strides"]
    per_layer = len(facts["anchor_aspect_ratios"]) + (facts["anchor_interpolated_scale_aspect_ratio"] > 0)
    out = []
    layer = 0
    while layer < facts["anchor_num_layers"]:
        last = layer
        while last < len(strides) and strides[last] == strides[layer]:
            last += 1
        count = per_layer * (last - layer)
        rows = int(np.ceil(facts["anchor_input_height"] / strides[layer]))
        cols = int(np.ceil(facts["anchor_input_width"] / strides[layer]))
        for y in range(rows):
            for x in range(cols):
                for _ in range(count):
                    out.append([(x + facts["anchor_offset_x"]) / cols, (y + facts["anchor_offset_y"]) / rows])
        layer = last
    return np.array(out, np.float32)


def decode_detections(regressors: np.ndarray, logits: np.ndarray, anchors: np.ndarray, facts: dict) -> list[dict]:
    """TensorsToDetectionsCalculator (reverse_output_order: x before y), boxes as
    (xmin, ymin, xmax, ymax) and keypoints, normalised to the 224² input; scores clipped
    to ±100 and put through a sigmoid; kept at or above min_score_thresh, boxes of
    negative size dropped."""
    raw = regressors.reshape(-1, facts["num_coords"]).astype(np.float32)
    scale = np.float32(facts["x_scale"])
    scores = 1.0 / (1.0 + np.exp(-np.clip(logits.reshape(-1).astype(np.float64), -100, 100)))
    out = []
    for i in np.nonzero(scores >= facts["min_score_thresh"])[0]:
        ax, ay = anchors[i]
        cx, cy = raw[i, 0] / scale + ax, raw[i, 1] / scale + ay
        w, h = raw[i, 2] / scale, raw[i, 3] / scale
        box = [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]
        if not (box[2] - box[0] >= 0 and box[3] - box[1] >= 0):
            continue
        keypoints = [[raw[i, 4 + 2 * k] / scale + ax, raw[i, 5 + 2 * k] / scale + ay]
                     for k in range(facts["num_keypoints"])]
        out.append({"anchor": int(i), "score": float(scores[i]), "box": [float(v) for v in box],
                    "keypoints": [[float(x), float(y)] for x, y in keypoints]})
    return out


def iou(a: list[float], b: list[float]) -> float:
    ix = min(a[2], b[2]) - max(a[0], b[0])
    iy = min(a[3], b[3]) - max(a[1], b[1])
    if ix < 0 or iy < 0:
        return 0.0
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def weighted_nms(detections: list[dict], threshold: float) -> list[dict]:
    """NonMaxSuppressionCalculator, WEIGHTED: take the best remaining detection, the
    remaining ones overlapping it by IoU > threshold (itself included) are averaged,
    weighted by score, into one with the best one's score; repeat on the rest."""
    remaining = sorted(detections, key=lambda d: -d["score"])
    out = []
    while remaining:
        best = remaining[0]
        group = [d for d in remaining if iou(d["box"], best["box"]) > threshold]
        rest = [d for d in remaining if iou(d["box"], best["box"]) <= threshold]
        weights = np.array([d["score"] for d in group], np.float64)
        box = (np.array([d["box"] for d in group]) * weights[:, None]).sum(0) / weights.sum()
        keypoints = (np.array([d["keypoints"] for d in group]) * weights[:, None, None]).sum(0) / weights.sum()
        out.append({"score": best["score"], "box": box.tolist(), "keypoints": keypoints.tolist(),
                    "merged": len(group)})
        if len(rest) == len(remaining):
            break
        remaining = rest
    return out


def to_image(detection: dict, region: dict) -> dict:
    """DetectionLetterboxRemovalCalculator, then to pixels: a point u of the letterboxed
    square is at cx - side/2 + u·side in the image."""
    def px(u, v):
        return [region["cx"] - region["side"] / 2 + u * region["side"],
                region["cy"] - region["side"] / 2 + v * region["side"]]
    x0, y0 = px(*detection["box"][:2])
    x1, y1 = px(*detection["box"][2:])
    return {"score": detection["score"], "box": [x0, y0, x1, y1],
            "keypoints": [px(u, v) for u, v in detection["keypoints"]], "merged": detection["merged"]}


def alignment_roi(centre: list[float], scale_point: list[float], scale: float) -> dict:
    """AlignmentPointsRectsCalculator (start = centre, end = scale point, target 90°) then
    RectTransformationCalculator (scale 1.25, square_long), in pixels: a square of side
    scale · 2 · |end - start| around `centre`, rotated by 90° - atan2(-(dy), dx)
    (normalised to [-π, π)). The axis-aligned crop the Rust code takes contains it:
    side · (|cos r| + |sin r|)."""
    dx, dy = scale_point[0] - centre[0], scale_point[1] - centre[1]
    side = 2.0 * float(np.hypot(dx, dy)) * scale
    rotation = np.pi / 2 - np.arctan2(-dy, dx)
    rotation = rotation - 2 * np.pi * np.floor((rotation + np.pi) / (2 * np.pi))
    return {"cx": float(centre[0]), "cy": float(centre[1]), "side": side, "rotation": float(rotation),
            "axis_aligned_side": float(side * (abs(np.cos(rotation)) + abs(np.sin(rotation))))}


def decode_all_landmarks(outputs: list[np.ndarray], region: dict, facts: dict) -> np.ndarray:
    """All 39 landmarks (x, y in image pixels) of a landmark run on an axis-aligned square."""
    raw = outputs[0].reshape(NUM_LANDMARKS, 5)
    xy = raw[:, :2] / np.array([facts["landmark_input_width"], facts["landmark_input_height"]], np.float32)
    xy = refine_from_heatmap(xy, outputs[3][0], facts["refine_kernel_size"], facts["refine_min_confidence"])
    return np.stack([region["cx"] + (xy[:, 0].astype(np.float64) - 0.5) * region["side"],
                     region["cy"] + (xy[:, 1].astype(np.float64) - 0.5) * region["side"]], 1)


def project_mask(logits: np.ndarray, region: dict, width: int, height: int) -> np.ndarray:
    """TensorsToSegmentation (sigmoid) then WarpAffine back into the image (bilinear,
    BORDER_ZERO): each image pixel centre inside the crop samples the 256² mask (index
    space, edges clamped), pixels outside the crop are 0."""
    mask = 1.0 / (1.0 + np.exp(-logits.reshape(INPUT_SIZE, INPUT_SIZE).astype(np.float64)))
    origin_x, origin_y = region["cx"] - region["side"] / 2, region["cy"] - region["side"] / 2
    step = INPUT_SIZE / region["side"]
    us = (np.arange(width) + 0.5 - origin_x) * step  # in [0, 256] inside the crop
    vs = (np.arange(height) + 0.5 - origin_y) * step
    inside = ((vs >= 0) & (vs <= INPUT_SIZE))[:, None] & ((us >= 0) & (us <= INPUT_SIZE))[None, :]
    x, y = us - 0.5, vs - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[None, :], (y - y0)[:, None]
    xa, xb = np.clip(x0, 0, INPUT_SIZE - 1).astype(int), np.clip(x0 + 1, 0, INPUT_SIZE - 1).astype(int)
    ya, yb = np.clip(y0, 0, INPUT_SIZE - 1).astype(int), np.clip(y0 + 1, 0, INPUT_SIZE - 1).astype(int)
    top = mask[ya][:, xa] * (1 - fx) + mask[ya][:, xb] * fx
    bottom = mask[yb][:, xa] * (1 - fx) + mask[yb][:, xb] * fx
    return np.where(inside, top * (1 - fy) + bottom * fy, 0.0)


def find_person(image: np.ndarray, detector, landmarker, facts: dict, detector_facts: dict,
                anchors: np.ndarray) -> dict:
    """The whole pipeline on one photo, as crates/avatargen/src/keypoints/person.rs runs
    it: detector → best detection → its ROI (as an axis-aligned square containing the
    rotated one) → landmarks → ROI from auxiliary landmarks 33 and 34 → landmarks again."""
    height, width, _ = image.shape
    tensor, letterbox = detector_input(image)
    regressors, logits = tflite_outputs(detector, tensor)
    found = [to_image(d, letterbox) for d in weighted_nms(
        decode_detections(regressors, logits, anchors, detector_facts),
        detector_facts["nms_min_suppression_threshold"])]
    above = np.nonzero(1 / (1 + np.exp(-np.clip(logits.ravel().astype(np.float64), -100, 100))) >= detector_facts["min_score_thresh"])[0]
    out = {
        "detector_input_sum": float(tensor.astype(np.float64).sum()),
        "letterbox": letterbox,
        # The raw outputs of the anchors that pass the score threshold (the rest only
        # ever matter through the threshold), and a checksum of all.
        "raw_anchors": [{"anchor": int(i), "logit": float(logits.ravel()[i]),
                         "regressors": [float(v) for v in regressors.reshape(-1, 12)[i]]} for i in above],
        "regressors_abs_sum": float(np.abs(regressors.astype(np.float64)).sum()),
        "best_logit": float(logits.max()),
        "detections": found,
    }
    if not found:
        return out
    best = found[0]
    scale = detector_facts["detection_roi_scale"][0]
    roi = alignment_roi(best["keypoints"][0], best["keypoints"][1], scale)
    first = {"cx": roi["cx"], "cy": roi["cy"], "side": roi["axis_aligned_side"]}
    outputs = tflite_outputs(landmarker, crop(image, first["cx"], first["cy"], first["side"]))
    out.update({"detection_roi": roi, "first_pose_score": float(outputs[1].ravel()[0])})
    if out["first_pose_score"] <= facts["pose_presence_threshold"]:
        return out
    begin, end = detector_facts["auxiliary_landmarks"]
    aux = decode_all_landmarks(outputs, first, facts)[begin:end]
    tracked = alignment_roi(aux[0].tolist(), aux[1].tolist(), detector_facts["landmarks_roi_scale"][0])
    second = {"cx": tracked["cx"], "cy": tracked["cy"], "side": tracked["axis_aligned_side"]}
    outputs = tflite_outputs(landmarker, crop(image, second["cx"], second["cy"], second["side"]))
    decoded = decode(outputs, second["cx"], second["cy"], second["side"], facts)
    mask = project_mask(outputs[2], second, width, height)
    out.update({
        "landmarks_roi": tracked,
        "region": second,
        **decoded,
        "world": outputs[4].reshape(NUM_LANDMARKS, 3)[:BODY_LANDMARKS].astype(np.float64).tolist(),
        "mask_sum": float(mask.sum()),
        # Every 8th pixel of the projected mask, rows then columns, from pixel (4, 4).
        "mask_samples_every": 8,
        "mask_samples": [[float(v) for v in row] for row in mask[4::8, 4::8]],
    })
    return out


# Inputs of the detection fixture: the reference image as it is, pasted off centre onto a
# larger non-square canvas, and a blank canvas (the Rust tests rebuild them the same way).
DETECTION_CASES = [
    {"name": "reference", "canvas": None},
    {"name": "pasted on a canvas", "canvas": {"width": 480, "height": 352, "fill": 230, "paste_at": [170, 60]}},
    {"name": "blank", "canvas": {"width": 320, "height": 240, "fill": 230, "paste_at": None}},
]


def case_image(reference: np.ndarray, canvas: dict | None) -> np.ndarray:
    if canvas is None:
        return reference
    out = np.full((canvas["height"], canvas["width"], 3), canvas["fill"], np.uint8)
    if canvas["paste_at"] is not None:
        x, y = canvas["paste_at"]
        h, w, _ = reference.shape
        out[y:y + h, x:x + w] = reference
    return out


def compare_detector(interpreter, other, inputs: dict, tolerance_px: float) -> None:
    """Another run of the detector (an onnxruntime session or a TFLite interpreter)
    against the original TFLite interpreter, on the raw outputs: box and keypoint offsets
    (in 224² input pixels) and score logits."""
    worst = 0.0
    for name, tensor in inputs.items():
        ref = tflite_outputs(interpreter, tensor)
        if hasattr(other, "invoke"):
            got = tflite_outputs(other, tensor)
        else:
            got = other.run(None, {other.get_inputs()[0].name: tensor[None].astype(np.float32)})
        px = float(np.abs(ref[0] - got[0]).max())
        logit = float(np.abs(ref[1] - got[1]).max())
        print(f"  {name:28} regressors {px:.2e} px, score logits {logit:.2e}, best logit {float(ref[1].max()):+.2f}")
        worst = max(worst, px, logit)
    if worst > tolerance_px:
        sys.exit(f"ONNX and TFLite detector outputs differ by {worst} (> {tolerance_px})")


def detection_fixture(reference_path: Path, detector, landmarker, facts: dict, detector_facts: dict) -> dict:
    from PIL import Image

    reference = np.asarray(Image.open(reference_path).convert("RGB"))
    anchors = ssd_anchors(detector_facts)
    if len(anchors) != detector_facts["num_boxes"]:
        sys.exit(f"{len(anchors)} anchors, the detector has {detector_facts['num_boxes']} boxes")
    cases = []
    for case in DETECTION_CASES:
        image = case_image(reference, case["canvas"])
        result = find_person(image, detector, landmarker, facts, detector_facts, anchors)
        cases.append({**case, "width": int(image.shape[1]), "height": int(image.shape[0]), **result})
    probe = [0, 1, 2, 1567, 1568, 1959, 1960, 2253]
    return {
        "about": ("TFLite (MediaPipe's original pose_detection.tflite and pose_landmark_full.tflite) on "
                  "reference.png and canvases made from it, decoded in numpy as MediaPipe's calculators do; "
                  "written by tools/convert_blazepose.py"),
        "mediapipe": MEDIAPIPE_VERSION,
        "detector_sha256": DETECTOR_SHA256,
        "landmark_sha256": TFLITE_SHA256,
        "image": reference_path.name,
        "image_sha256": sha256(reference_path.read_bytes()),
        "box_layout": "xmin, ymin, xmax, ymax in image pixels; keypoints x, y in image pixels",
        "regressor_layout": "x, y, w, h, then 4 keypoints x, y; in 224² input pixels relative to the anchor",
        "point_layout": "x_px, y_px, visibility, presence",
        "anchor_count": len(anchors),
        "anchors": [{"index": i, "x": float(anchors[i, 0]), "y": float(anchors[i, 1])} for i in probe],
        "cases": cases,
    }


def licence_text(apache: str) -> str:
    # The wheel's LICENSE is Apache-2.0 followed by notices for files this model does not use.
    apache = apache.split("=" * 20)[0].rstrip() + "\n"
    return (
        "pose_landmark_full.onnx and pose_detection.onnx are format conversions of MediaPipe's\n"
        "BlazePose GHUM 3D landmark model (pose_landmark_full.tflite) and BlazePose person detector\n"
        "(pose_detection.tflite), Copyright Google LLC / The MediaPipe Authors, taken from the PyPI\n"
        f"wheel mediapipe=={MEDIAPIPE_VERSION} (https://github.com/google-ai-edge/mediapipe).\n"
        "The wheel is licensed under Apache-2.0 (text below); the model card states the same for\n"
        f"the model: {MODEL_CARD}\n"
        "Changes: converted from TFLite to ONNX with tf2onnx (opset 17), weights kept as float16,\n"
        "outputs renamed (the landmark model's to the model card's names, the detector's to\n"
        "regressors and classificators); the detector's sparse weights were expanded to dense\n"
        "ones (the same values). No weight was changed.\n"
        "\n"
        "The licence, as shipped in the wheel (mediapipe-0.10.21.dist-info/LICENSE):\n"
        "\n" + apache
    )


# ---------------------------------------------------------------------------------------


def write_atomically(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, delete=False) as tmp:
        tmp.write(data)
    os.chmod(tmp.name, 0o644)
    os.replace(tmp.name, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("assets/keypoints/pose_landmark_full.onnx"))
    parser.add_argument("--reference-image", type=Path, default=Path("assets/keypoints/reference.png"))
    parser.add_argument("--reference-json", type=Path, default=Path("assets/keypoints/reference.json"))
    parser.add_argument("--cache", type=Path, default=Path("target/blazepose"),
                        help="where the wheel is downloaded to (and read from on later runs)")
    parser.add_argument("--weights", choices=["float16", "float32"], default="float16")
    parser.add_argument("--tolerance-px", type=float, default=0.01)
    parser.add_argument("--detector-out", type=Path, default=Path("assets/keypoints/pose_detection.onnx"))
    parser.add_argument("--detection-json", type=Path, default=Path("assets/keypoints/reference_detection.json"))
    parser.add_argument("--detector-tolerance", type=float, default=0.01,
                        help="largest |ONNX - TFLite| on the detector's raw outputs (input px, logits)")
    args = parser.parse_args()

    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")  # TensorFlow's start-up chatter
    import warnings
    warnings.filterwarnings("ignore", message=".*tf.lite.Interpreter is deprecated.*")
    import onnxruntime
    import tensorflow as tf

    print("1. wheel")
    wheel = wheel_path(args.cache)
    tflite, library, licence = read_wheel(wheel)
    print(f"  {wheel.name}: {TFLITE_IN_WHEEL}, {len(tflite)} bytes, sha256 {TFLITE_SHA256}")
    tflite_path = args.cache / "pose_landmark_full.tflite"
    write_atomically(tflite_path, tflite)

    print("2. MediaPipe's graph (PoseLandmarkByRoiCpu, TensorsToPoseLandmarksAndSegmentation)")
    facts = graph_facts(library)
    check_graph(facts)

    print(f"3. tf2onnx {__import__('tf2onnx').__version__}, opset {OPSET}, weights {args.weights}")
    model = convert(tflite_path, args.weights, OUTPUT_NAMES, OUTPUT_SHAPES,
                    f"MediaPipe BlazePose GHUM 3D landmark model (full), from the PyPI wheel "
                    f"mediapipe=={MEDIAPIPE_VERSION} ({TFLITE_IN_WHEEL}, sha256 {TFLITE_SHA256}); "
                    f"converted by tools/convert_blazepose.py. Apache-2.0, Google. Model card: {MODEL_CARD}")
    data = model.SerializeToString()
    write_atomically(args.out, data)
    print(f"  {args.out}: {len(data)} bytes, sha256 {sha256(data)}")

    print("4. ONNX (onnxruntime) against TFLite")
    interpreter = tf.lite.Interpreter(model_path=str(tflite_path), num_threads=1)
    interpreter.allocate_tensors()
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    session = onnxruntime.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    inputs = {
        "uniform noise": rng.random((INPUT_SIZE, INPUT_SIZE, 3), dtype=np.float32),
        "mid grey": np.full((INPUT_SIZE, INPUT_SIZE, 3), 0.5, np.float32),
    }
    if args.reference_image.is_file():
        from PIL import Image
        image = np.asarray(Image.open(args.reference_image).convert("RGB"))
        height, width, _ = image.shape
        inputs[f"{args.reference_image.name}"] = crop(image, width / 2, height / 2, float(max(width, height)))
        inputs[f"{args.reference_image.name}, zoomed"] = crop(image, width * 0.5, height * 0.4, 0.7 * max(width, height))
    compare(interpreter, session, inputs, args.tolerance_px)

    print("5. fixture")
    if args.reference_image.is_file():
        reference = fixture(args.reference_image, interpreter, facts)
        text = json.dumps(reference, indent=1) + "\n"
        write_atomically(args.reference_json, text.encode())
        for case in reference["cases"]:
            print(f"  {case['region']['name']:16} pose score {case['pose_score']:.3f}")
        print(f"  {args.reference_json}: {len(text)} bytes")
    else:
        print(f"  {args.reference_image} not found: no fixture written")

    print("6. the person detector: MediaPipe's graph (PoseDetectionCpu, PoseDetectionToRoi, PoseLandmarksToRoi)")
    detector_facts = detector_graph_facts(library)
    check_facts(detector_facts, EXPECTED_DETECTOR_GRAPH, "detector.rs / person.rs")
    detector_tflite = read_detector(wheel)
    print(f"  {DETECTOR_IN_WHEEL}, {len(detector_tflite)} bytes, sha256 {DETECTOR_SHA256}")
    detector_path = args.cache / "pose_detection.tflite"
    write_atomically(detector_path, detector_tflite)
    dense_path = args.cache / "pose_detection_dense.tflite"
    write_atomically(dense_path, densify(detector_tflite))
    detector_model = convert(dense_path, args.weights, DETECTOR_OUTPUT_NAMES, DETECTOR_OUTPUT_SHAPES,
                             f"MediaPipe BlazePose person detector, from the PyPI wheel mediapipe=={MEDIAPIPE_VERSION} "
                             f"({DETECTOR_IN_WHEEL}, sha256 {DETECTOR_SHA256}), sparse weights densified; "
                             f"converted by tools/convert_blazepose.py. Apache-2.0, Google. Model card: {MODEL_CARD}")
    detector_data = detector_model.SerializeToString()
    write_atomically(args.detector_out, detector_data)
    print(f"  {args.detector_out}: {len(detector_data)} bytes, sha256 {sha256(detector_data)}")
    detector = tf.lite.Interpreter(model_path=str(detector_path), num_threads=1)
    detector.allocate_tensors()
    detector_session = onnxruntime.InferenceSession(detector_data, options, providers=["CPUExecutionProvider"])
    dense = tf.lite.Interpreter(model_path=str(dense_path), num_threads=1)
    dense.allocate_tensors()
    size = DETECTOR_INPUT_SIZE
    detector_inputs = {
        "uniform noise": rng.random((size, size, 3), dtype=np.float32) * 2 - 1,
        "mid grey": np.zeros((size, size, 3), np.float32),
    }
    if args.reference_image.is_file():
        from PIL import Image
        reference_image = np.asarray(Image.open(args.reference_image).convert("RGB"))
        for case in DETECTION_CASES:
            detector_inputs[case["name"]] = detector_input(case_image(reference_image, case["canvas"]))[0]
    print("  densified TFLite against the original TFLite")
    compare_detector(detector, dense, detector_inputs, 1e-6)
    print("  ONNX (onnxruntime) against the original TFLite")
    compare_detector(detector, detector_session, detector_inputs, args.detector_tolerance)
    if args.reference_image.is_file():
        detection = detection_fixture(args.reference_image, detector, interpreter, facts, detector_facts)
        text = json.dumps(detection, indent=1) + "\n"
        write_atomically(args.detection_json, text.encode())
        for case in detection["cases"]:
            best = case["detections"][0] if case["detections"] else None
            print(f"  {case['name']:20} {len(case['detections'])} detections"
                  + (f", best score {best['score']:.3f}, box {np.round(best['box'], 1).tolist()}, "
                     f"pose score {case.get('pose_score')}, region {case.get('region')}" if best else ""))
        print(f"  {args.detection_json}: {len(text)} bytes")

    print("7. licence")
    licence_path = args.out.parent / "LICENSE-mediapipe.txt"
    write_atomically(licence_path, licence_text(licence).encode())
    print(f"  {licence_path}")


if __name__ == "__main__":
    main()
