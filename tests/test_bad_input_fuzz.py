"""Fuzz (hypothesis, derandomized): random bad models, readings and options given to
`diagnose` end in a result or in a documented exception (ValueError / TypeError, and
IndexError from `suspect_names`) whose message names the argument or object at fault,
never in an error from inside NumPy or JAX."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import scs_jax as scs

# what a message may name: an argument, or an object or node of the model
_NAMES = (
    "readings",
    "pfa",
    "test",
    "candidates",
    "params",
    "chunk",
    "mode",
    "sigma",
    "model",
    "'pump'",
    "'mix'",
    "'pm'",
    "'fm'",
    "'bm'",
    "'tm'",
    "'g'",
    "'flwo'",
    "'nope'",
)


def _model(sigma, k, port, group):
    comps = [scs.Gain("pump", "power", "flow", k=k), scs.Adder("mix", (port, "bypass"), "total")]
    sensors = [
        scs.Sensor("pm", "power", sigma),
        scs.Sensor("fm", "flow", 0.1),
        scs.Sensor("bm", "bypass", 0.1),
        scs.Sensor("tm", "total", 0.1),
    ]
    groups = [scs.Group("g", group)] if group is not None else []
    return scs.Model(comps, sensors, groups).build()


_READINGS = st.one_of(
    st.just("ok"),
    st.just("inf"),
    st.just("strings"),
    st.just("float16"),
    st.just("3d"),
    st.just("wide"),
    st.just("empty"),
    st.just("nan"),
)


def _readings(kind, rng):
    z = rng.normal(size=(6, 4))
    return {
        "ok": z,
        "inf": np.where(np.arange(4) == 2, np.inf, z),
        "strings": z.astype(str),
        "float16": z.astype(np.float16),
        "3d": z[None],
        "wide": np.zeros((6, 5)),
        "empty": np.zeros((0, 4)),
        "nan": np.full((6, 4), np.nan),
    }[kind]


@settings(derandomize=True, max_examples=40, deadline=None)
@given(
    sigma=st.sampled_from([0.05, -1.0, float("nan"), "0.1", 0.0]),
    k=st.sampled_from([2.0, float("inf"), 1.5]),
    port=st.sampled_from(["flow", "flwo"]),
    group=st.sampled_from([None, ("pm", "fm"), "pm", ("nope",)]),
    readings=_READINGS,
    pfa=st.sampled_from([0.01, 0.0, 1.0, -0.5, [0.01] * 3, "x", {"flow": 0.02}, {"nope": 0.1}]),
    candidates=st.sampled_from(["singles", "pairs", ["pump"], ["nope"], [], 5]),
    chunk=st.sampled_from([None, 0, 3, -2, 2.5]),
    mode=st.sampled_from(["one_pass", "global", "nope"]),
)
def test_fuzz_diagnose_ends_in_a_result_or_a_named_error(
    sigma, k, port, group, readings, pfa, candidates, chunk, mode
):
    import warnings

    rng = np.random.default_rng(0)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # warnings are documented outcomes too
            model = _model(sigma, k, port, group)
            out = scs.diagnose(
                model,
                _readings(readings, rng),
                pfa=pfa,
                candidates=candidates,
                chunk=chunk,
                mode=mode,
            )
    except (ValueError, TypeError) as e:
        msg = str(e)
        assert any(name in msg for name in _NAMES), msg
        assert "Traceback" not in msg
        return
    assert out.suspects.shape[0] == out.detected.shape[0]
    assert np.asarray(out.suspects).dtype == bool
