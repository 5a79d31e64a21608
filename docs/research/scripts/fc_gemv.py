"""Where the car's 2x over torch goes: the CAE's two fully connected layers, per runtime, one thread.

    python docs/research/scripts/fc_gemv.py            # a table
    python docs/research/scripts/fc_gemv.py --json     # one JSON object

For one frame the Table I CAE's FC layers are matrix-vector products (4096 -> 256 and 256 -> 4096,
4 MB of float32 weights each: half the model's multiply-adds, all of its weights). This times each
layer alone, side by side in alternating blocks: onnxruntime (the export's own Gemm node, and the
other standard forms of the same product: MatMul, a 1x1 Conv) against torch's ``nn.Linear`` and
numpy's BLAS ``W @ x`` (also held to one thread), with the caches flushed between calls (on the car the convolutions and the
other layer run in between) and warm. When onnxruntime and torch spend the same time here, the
part's speed-up over torch comes from the rest of the graph alone (docs/research/, latency).
"""
import argparse
import json
import sys
import time

import numpy as np


def _onnx_layer(kind, weight, bias):
    """A one-node ONNX model computing relu(x @ weight.T + bias) in the form ``kind``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    n_out, n_in = weight.shape
    inits = [numpy_helper.from_array(bias, "b")]
    if kind == "Gemm (the export's)":
        inits.append(numpy_helper.from_array(weight, "W"))
        nodes = [helper.make_node("Gemm", ["x", "W", "b"], ["g"], transB=1)]
        x_shape = [1, n_in]
    elif kind == "MatMul + Add":
        inits.append(numpy_helper.from_array(np.ascontiguousarray(weight.T), "W"))
        nodes = [helper.make_node("MatMul", ["x", "W"], ["m"]), helper.make_node("Add", ["m", "b"], ["g"])]
        x_shape = [1, n_in]
    else:   # 1x1 Conv
        inits.append(numpy_helper.from_array(weight.reshape(n_out, n_in, 1, 1), "W"))
        nodes = [helper.make_node("Conv", ["x", "W", "b"], ["g"])]
        x_shape = [1, n_in, 1, 1]
    nodes.append(helper.make_node("Relu", ["g"], ["y"]))
    y_shape = [1, n_out] if len(x_shape) == 2 else [1, n_out, 1, 1]
    graph = helper.make_graph(nodes, "fc", [helper.make_tensor_value_info("x", TensorProto.FLOAT, x_shape)],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, y_shape)], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 7
    onnx.checker.check_model(model)
    return model.SerializeToString(), x_shape


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=600, help="timed calls per runner and cache state")
    ap.add_argument("--block", type=int, default=50, help="calls per block; blocks alternate between runners")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)

    import onnxruntime
    import threadpoolctl
    import torch
    from donkey_latref.offline.model import CAE, CAEConfig
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cae = CAE(CAEConfig()).eval()
    flush = np.ones(16 * 1024 * 1024 // 4, np.float32)       # 16 MB: more than this machine's L2
    results = {}
    # numpy's OpenBLAS would use every core for a 4096 x 256 product: one thread, like the other two
    with threadpoolctl.threadpool_limits(1):
        for layer_name, linear in (("encoder_fc", cae.encoder_fc[0]), ("decoder_fc", cae.decoder_fc[0])):
            weight = linear.weight.detach().numpy().astype(np.float32)
            bias = linear.bias.detach().numpy().astype(np.float32)
            x = np.random.default_rng(0).standard_normal((1, weight.shape[1])).astype(np.float32)
            runners = {}
            for kind in ("Gemm (the export's)", "MatMul + Add", "1x1 Conv"):
                model, x_shape = _onnx_layer(kind, weight, bias)
                opts = onnxruntime.SessionOptions()
                opts.intra_op_num_threads = opts.inter_op_num_threads = 1
                sess = onnxruntime.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
                feed = {"x": x.reshape(x_shape)}
                runners["onnxruntime " + kind] = (lambda s=sess, f=feed: s.run(None, f))
            xt = torch.from_numpy(x)

            def torch_linear():
                with torch.inference_mode():
                    linear(xt).relu_()
            runners["torch nn.Linear"] = torch_linear
            runners["numpy W @ x (BLAS)"] = lambda: np.maximum(weight @ x[0] + bias, 0)   # 1 thread: see main
            times = {(name, cold): [] for name in runners for cold in (True, False)}
            for fn in runners.values():
                fn()
            for b in range(0, args.calls, args.block):
                order = list(runners) if (b // args.block) % 2 == 0 else list(runners)[::-1]
                for name in order:
                    for cold in (True, False):
                        for _ in range(args.block):
                            if cold:
                                flush.sum()
                            t0 = time.perf_counter()
                            runners[name]()
                            times[(name, cold)].append(time.perf_counter() - t0)
            results[layer_name] = {"shape": "%d -> %d" % (weight.shape[1], weight.shape[0]),
                                   "runners": {name: {"cold_us": float(np.median(times[(name, True)]) * 1e6),
                                                      "warm_us": float(np.median(times[(name, False)]) * 1e6)}
                                               for name in runners}}
    out = {"layers": results, "onnxruntime": onnxruntime.__version__, "torch": torch.__version__,
           "numpy": np.__version__, "threads": 1, "numpy_blas_threads": 1}
    if args.json:
        print(json.dumps(out, sort_keys=True))
        return 0
    for layer_name, r in results.items():
        print("%s (%s, 4 MB of weights), 1 thread, median of %d calls" % (layer_name, r["shape"], args.calls))
        print("| runner | caches flushed, us | warm, us |")
        print("|---|---|---|")
        for name, t in r["runners"].items():
            print("| %s | %.0f | %.0f |" % (name, t["cold_us"], t["warm_us"]))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
