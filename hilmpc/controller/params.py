"""The run-time parameters of the generated controller (``hilmpc_params`` in ``hilmpc.h``):
one list of their fields, from which both the C of the defaults (``hilmpc_params.c``: the
initialiser and the field table ``hilmpc_param_fields``) and the values a foreign caller
writes into the struct at run time (:class:`hilmpc.controller.sil.CController`) are made, so
that a retuned controller runs the compiled step without compiling it again.

A matrix is flattened row-major (``"C"``) or column-major (``"F"``), as the C step reads
it; the values come from :func:`hilmpc.controller.functions.default_parameters`.
"""

from __future__ import annotations

import numpy as np

# (field, C type, flattening): every field of hilmpc_params in the struct's order; a
# field missing from a parameter set (the MHE's without the MHE, the identifier's without
# the identification) is left out of the initialiser (zero) and of the table
FIELDS: tuple[tuple[str, str, str | None], ...] = (
    ("model_hash", "uint64", None), ("Tc", "double", None), ("n_a", "int", None),
    ("nis_limit", "double", None), ("nis_gate", "double", None),
    ("rock_range", "double", "C"), ("blind_time", "double", None),
    ("max_gap", "int64", None), ("constrained", "int", None),
    ("limit", "double", "C"), ("rate", "double", "C"), ("effort0", "double", "C"),
    ("scale", "double", "C"), ("mpc_gain", "double", "C"), ("G", "double", "C"),
    ("x0", "double", "C"), ("xa0", "double", "C"), ("w0", "double", "C"),
    ("P0", "double", "F"), ("P_prior_ss", "double", "F"), ("P_post_ss", "double", "F"),
    ("K_ss", "double", "C"), ("S_inv_ss", "double", "C"), ("Q", "double", "F"),
    ("R", "double", "F"), ("H", "double", "F"),
    ("mhe_Kz", "double", "C"), ("mhe_EN", "double", "C"), ("mhe_E1", "double", "C"),
    ("mhe_lo", "double", "C"), ("mhe_hi", "double", "C"), ("mhe_H", "double", "F"),
    ("x_sw0", "double", "C"), ("law0", "double", "C"),
    ("theta0", "double", "C"), ("P_theta0", "double", "F"), ("mem0", "double", "C"))

# the C type's code in the field table (HILMPC_PARAM_* of hilmpc.h) and its ctypes width
TYPE_CODES = {"double": 0, "int": 1, "int64": 2, "uint64": 3}


def flat_parameters(params: dict) -> list[tuple[str, str, np.ndarray]]:
    """(field, C type, values as the C reads them) of every field ``params`` sets, in the
    struct's order; a scalar is a one-element array. A key of ``params`` that is not a
    field is an error (a parameter the C would never see)."""
    known = {name for name, _, _ in FIELDS}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"not fields of hilmpc_params: {', '.join(unknown)}")
    out = []
    for name, ctype, order in FIELDS:
        if name not in params:
            continue
        v = np.asarray(params[name])
        values = v.ravel(order=order or "C")
        if ctype != "double":
            values = values.astype(np.uint64 if ctype == "uint64" else np.int64)
        else:
            values = values.astype(float)
        out.append((name, ctype, values))
    return out


def _initialiser(name: str, ctype: str, values: np.ndarray, array: bool) -> str:
    if ctype == "uint64":
        return f"    .{name} = UINT64_C(0x{int(values[0]):016x}),\n"
    if ctype != "double":
        return f"    .{name} = {int(values[0])},\n"
    if not array:
        return f"    .{name} = {values[0]:.17g},\n"
    body = ",\n    ".join(", ".join(f"{x:.17g}" for x in values[i:i + 6])
                          for i in range(0, values.size, 6))
    return f"    .{name} = {{\n    {body}\n    }},\n"


def params_source(params: dict) -> str:
    """``hilmpc_params.c``: the default parameters ``params`` (with ``model_hash``) and
    the field table of the fields they set."""
    orders = {name: order for name, _, order in FIELDS}
    flat = flat_parameters(params)
    text = ('/* Default run-time parameters and the table of their fields, written by '
            '`hilmpc codegen`. */\n#include "hilmpc.h"\n\n'
            "const hilmpc_params hilmpc_default_params = {\n")
    for name, ctype, values in flat:
        text += _initialiser(name, ctype, values, orders[name] is not None)
    text += "};\n\n#define FIELD(name, type) \\\n" \
            "    {#name, offsetof(hilmpc_params, name), \\\n" \
            "     sizeof(((hilmpc_params *)0)->name) / sizeof(((hilmpc_params *)0)->name" \
            "[0]), type}\n" \
            "#define SCALAR(name, type) {#name, offsetof(hilmpc_params, name), 1, type}\n" \
            "const hilmpc_param_field hilmpc_param_fields[] = {\n"
    for name, ctype, _ in flat:
        macro = "FIELD" if orders[name] is not None else "SCALAR"
        text += f"    {macro}({name}, HILMPC_PARAM_{ctype.upper()}),\n"
    return text + "    {NULL, 0, 0, 0}};\n"
