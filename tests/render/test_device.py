"""``render.device.evaluate``: the arrays it returns are the values it was given, bit for
bit, and the kernel it launches writes its outputs only after its last gather."""

from __future__ import annotations

import dataclasses
import re

import numpy as np


@dataclasses.dataclass
class Pair:
    a: object
    b: object = None


def test_evaluate_returns_every_value_bit_for_bit():
    """Floats with inf, NaN and -0, masks, 32- and 64-bit integers, a colour, in a dataclass,
    a dict and a tuple: each comes back equal bit for bit, evaluated, in its own type."""
    import drjit as dr
    import mitsuba as mi

    from mixray.render.device import evaluate

    x = mi.Float(np.array([1.5, -0.0, np.inf, np.nan, -3.0], np.float32)) * 1.0
    values = (
        Pair(x * 2.0, {"mask": x > 0, "colour": mi.Color3f(x, -x, x + 1.0)}),
        mi.UInt32(dr.arange(mi.UInt32, 5)) * 7 + 1,
        mi.Int32(dr.arange(mi.Int32, 5)) - 3,
        mi.UInt64(dr.arange(mi.UInt32, 5)) * (2**40 + 3),
    )
    out = evaluate(*values)
    expected = ((x * 2.0), x > 0, x, -x, x + 1.0, values[1], values[2], values[3])
    got = (out[0].a, out[0].b["mask"], *out[0].b["colour"], *out[1:])
    for e, g in zip(expected, got):
        assert type(e) is type(g) and g.state == dr.VarState.Evaluated
        e_np, g_np = np.array(e), np.array(g)
        assert e_np.tobytes() == g_np.tobytes()
    assert isinstance(out[0], Pair) and isinstance(out[0].b["colour"], mi.Color3f)


def kernel_order(capfd, make, launch) -> str:
    """The sequence of gathers (G) and stores (S) in the LLVM IR of the kernel ``launch``
    compiles for the arrays ``make`` returns."""
    import drjit as dr

    values = make()
    capfd.readouterr()
    dr.set_flag(dr.JitFlag.PrintIR, True)
    try:
        launch(values)
    finally:
        dr.set_flag(dr.JitFlag.PrintIR, False)
    ir = capfd.readouterr()
    text = ir.out + ir.err
    body = text[text.index("define void @drjit_") :]
    return "".join(
        "G" if "masked.gather" in line else "S"
        for line in body.splitlines()
        if re.search(r"call .*masked\.gather|^\s*store <", line)
    )


def test_evaluate_puts_every_gather_before_the_first_store(capfd):
    """Eight gathers into eight outputs: Dr.Jit's own eval stores each output as soon as it
    is computed, so gathers follow stores (the premise: were that to change, evaluate would
    be needless); through ``evaluate`` every gather precedes the first store."""
    import drjit as dr
    import mitsuba as mi

    from mixray.render.device import evaluate

    table = dr.arange(mi.Float, 64) * 1.5
    dr.eval(table)

    def make():
        index = dr.arange(mi.UInt32, 4096) * 7
        return [dr.gather(mi.Float, table, (index + k) % 64) for k in range(8)]

    plain = kernel_order(capfd, make, dr.eval)
    assert plain.count("G") == 8 and re.search("S.*G", plain)
    ordered = kernel_order(capfd, make, evaluate)
    assert ordered.count("G") == 8 and not re.search("S.*G", ordered)
