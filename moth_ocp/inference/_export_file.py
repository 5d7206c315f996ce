"""``moth-ocp export-c``: one network of a networks file, with its scalers, written as a
dependency-free C99 source and header (the source of :func:`moth_ocp.inference.network_c_source`)."""

from __future__ import annotations

import os

import numpy as np

from ._export import affine_maps, network_c_header, network_c_source

__all__ = ["export_network_c"]


def _scalers_from(meta: dict, scalers_file, path):
    from ..data import MinMaxScaler, load_scalers

    if scalers_file is not None:
        return load_scalers(scalers_file)
    try:
        d = meta["data"]
        return (
            MinMaxScaler(np.asarray(d["x_scaler"]["lo"]), np.asarray(d["x_scaler"]["hi"])),
            MinMaxScaler(np.asarray(d["y_scaler"]["lo"]), np.asarray(d["y_scaler"]["hi"])),
        )
    except (KeyError, TypeError) as e:
        raise ValueError(
            f"{path}: the networks file holds no scalers (metadata 'data' -> 'x_scaler'/'y_scaler' "
            f"missing: {e}); give the results folder's scalers JSON with --scalers"
        ) from None


def export_network_c(
    networks_file: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    index: int = 0,
    name: str = "predict",
    scalers_file: str | os.PathLike[str] | None = None,
    stem: str | None = None,
    arithmetic: str = "double",
) -> dict:
    """Write ``STEM.c`` and ``STEM.h`` (default stem: ``name``) for network ``index`` of a networks
    file (``nets.save_networks``; trained by ``moth-ocp train``/``prune``): dependency-free C99,
    weights baked in (the nonzeros after exact compaction), physical inputs and outputs.
    arithmetic: "double" (default) or "float" (inside the network; about twice as fast with
    AVX-512, ~4e-7 from the float64 result in scaled outputs).

    Scalers come from the file's metadata (``data.x_scaler``/``y_scaler``) or ``scalers_file``
    (``moth_ocp.data.save_scalers`` JSON).  Raises ValueError naming what is wrong: another
    architecture than 10 inputs / 7 outputs, missing scalers, an index out of range, non-finite
    weights.  Returns a summary dict (paths, architecture, nonzeros, digest).
    """
    import hashlib
    import re
    from pathlib import Path

    from nets import load_networks, mlp_from_meta

    from ..data import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS
    from ._sparse import compact_layers, layers_from_params

    path = Path(networks_file)
    if arithmetic not in ("double", "float"):
        raise ValueError(f"arithmetic must be 'double' or 'float', got {arithmetic!r}")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(f"--name must be a C identifier, got {name!r}")
    stem = stem or name
    params, masks, meta = load_networks(path)
    mlp = mlp_from_meta(meta)
    sizes = [int(np.shape(params.weights[0])[-2])] + [int(np.shape(w)[-1]) for w in params.weights]
    if sizes[0] != len(INPUT_NAMES) or sizes[-1] != len(OUTPUT_NAMES):
        raise ValueError(
            f"{path}: architecture {'-'.join(map(str, sizes))} has {sizes[0]} inputs and {sizes[-1]} "
            f"outputs; export-c needs the controller's {len(INPUT_NAMES)} inputs "
            f"({', '.join(INPUT_NAMES)}) and {len(OUTPUT_NAMES)} outputs ({', '.join(OUTPUT_NAMES)})"
        )
    P = int(np.shape(params.weights[0])[0]) if np.ndim(params.weights[0]) == 3 else 1
    if not 0 <= index < P:
        raise ValueError(f"{path}: --index {index} is out of range: the file holds {P} network(s)")
    xs_s, ys_s = _scalers_from(meta, scalers_file, path)
    if xs_s.lo.size != sizes[0] or ys_s.lo.size != sizes[-1]:
        raise ValueError(
            f"{path}: scalers have {xs_s.lo.size} inputs / {ys_s.lo.size} outputs, the network "
            f"{sizes[0]} / {sizes[-1]}"
        )
    ws, bs = layers_from_params(params, masks, index if np.ndim(params.weights[0]) == 3 else None)
    for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValueError(f"{path}: network {index} layer {i} has non-finite weights or biases")
    cw, cb, info = compact_layers(ws, bs, mlp.activation)
    xs, ys = affine_maps(xs_s, ys_s, sizes[0], sizes[-1])
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    n_dense = info["n_dense"]
    lines = [
        f"{stem}: a pruned hawkmoth controller network exported by `moth-ocp export-c` (moth_ocp).",
        f"Source: {path.name}, network index {index} of {P}, sha256 {digest}.",
        f"Architecture {'-'.join(map(str, sizes))}, activation {mlp.activation} (output linear); "
        f"sparsity {1 - info['nnz_before'] / n_dense:.4f} ({info['nnz_before']} of {n_dense} weights "
        f"nonzero); after exact compaction {info['nnz_after']} weights, hidden widths "
        f"{'-'.join(map(str, info['hidden_widths']))}.",
        f"int {name}(const double in[{sizes[0]}], double out[{sizes[-1]}]): physical units in and out, "
        "min-max scalers baked in.",
        "Inputs:  "
        + ", ".join(f"in[{i}] {n} [{u}]"
                    for i, (n, u) in enumerate(zip(INPUT_NAMES, INPUT_UNITS, strict=True))),
        "Outputs: "
        + ", ".join(f"out[{i}] {n} [{u}]"
                    for i, (n, u) in enumerate(zip(OUTPUT_NAMES, OUTPUT_UNITS, strict=True))),
        "Returns 0, or 1 + the index of the first non-finite input (out is then all NaN).",
        f"Arithmetic inside the network: {arithmetic}.",
        "Plain C99 with libm (-lm).  With GCC/Clang the activation is vectorised (define MOTH_PORTABLE",
        "to get the scalar loops with libm's tanh).",
    ]
    comment = "/*\n" + "\n".join(" * " + ln for ln in lines) + "\n */"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    guard = re.sub(r"[^A-Z0-9]", "_", stem.upper()) + "_H"
    src = network_c_source(cw, cb, mlp.activation, xs, ys, name=name, header=f"{stem}.h", comment=comment,
                           real=arithmetic)
    c_path, h_path = out / f"{stem}.c", out / f"{stem}.h"
    h_path.write_text(network_c_header(name, sizes[0], sizes[-1], guard, comment))
    c_path.write_text(src)
    return {
        "c": str(c_path),
        "h": str(h_path),
        "function": name,
        "sizes": sizes,
        "index": index,
        "nnz_pruned": info["nnz_before"],
        "nnz_after": info["nnz_after"],
        "n_dense": n_dense,
        "hidden_widths": info["hidden_widths"],
        "sha256": digest,
        "activation": mlp.activation,
    }
