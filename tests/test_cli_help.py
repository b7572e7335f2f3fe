"""The command line's help, and the JAX set-up it runs (`scs_jax.jaxconfig.configure`)."""

import itertools
import re
import subprocess
import sys
import textwrap

import pytest

from scs_jax import cli


def test_reproduce_help_describes_every_study(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["reproduce", "--help"])
    assert exit_.value.code == 0
    help_ = capsys.readouterr().out
    studies = dict(re.findall(r"^  ([\w-]+) +(\S.*)$", help_.split("studies:")[1], re.M))
    assert list(studies) == [*cli.STUDIES, "all"]
    assert studies["fig20"] == "Fig. 20, §4.4.1: spacecraft system P(FA) vs node P(FA)"
    assert studies["all"] == "every study above, in order"
    assert all(len(line) <= 80 for line in help_.split("studies:")[1].splitlines())


def test_unknown_study_is_refused_with_the_choices(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["reproduce", "fig99"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'fig99'" in err
    assert all(name in err for name in [*cli.STUDIES, "all"])


# One tiny kernel, compiled into (or loaded from) the cache in a fresh process.
_PROBE = textwrap.dedent(
    """
    import sys
    import jax, jax.numpy as jnp
    from jax import monitoring

    events = []
    monitoring.register_event_listener(lambda e, **kw: events.append(e))
    if sys.argv[2] == "configure":
        from scs_jax.jaxconfig import configure
        configure(sys.argv[1])
    else:
        jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    f = jax.jit(lambda x: jnp.sin(x) * 2 + 1)
    value = float(f(jnp.float32(0.5)))
    print(value, *(events.count(f"/jax/compilation_cache/cache_{e}") for e in ("hits", "misses")))
    """
)
_FEATURES = re.compile(rb"[+-][a-z0-9.\-]+(?:,[+-][a-z0-9.\-]+){5,}")


def _probe(cache, mode: str) -> tuple[str, str]:
    run = subprocess.run(
        [sys.executable, "-c", _PROBE, str(cache), mode], capture_output=True, timeout=120
    )
    assert run.returncode == 0, run.stderr.decode()
    return run.stdout.decode(), run.stderr.decode()


def _edit_features(cache, edit) -> None:
    """Rewrite the compile-machine features recorded in each cached kernel (same length)."""
    from jax._src import compilation_cache as cc

    entries = list(cache.glob("jit__lambda-*"))
    assert entries, "the probe's kernel was not cached"
    for entry in entries:
        blob, ms = cc.extract_executable_and_time(cc.decompress_executable(entry.read_bytes()))
        match = _FEATURES.search(blob)
        new = edit(match.group().split(b","))
        assert len(new) == len(match.group())
        blob = blob[: match.start()] + new + blob[match.end() :]
        entry.write_bytes(cc.compress_executable(cc.combine_executable_and_time(blob, ms)))


def _as_on_avx512(features: list[bytes]) -> bytes:
    """What XLA records on an AVX-512 host: its features plus +prefer-no-gather and
    +prefer-no-scatter (IrCompiler::build_target_machine). Room is made by dropping
    disabled ("-x") features, which the loader does not check."""
    extra = [b"+prefer-no-gather", b"+prefer-no-scatter"]
    room = sum(len(x) + 1 for x in extra)
    disabled = [x for x in features if x.startswith(b"-")]
    drop = next(
        c
        for r in (1, 2, 3)
        for c in itertools.combinations(disabled, r)
        if sum(len(x) + 1 for x in c) == room
    )
    return b",".join([x for x in features if x not in drop] + extra)


def _with_missing_isa(features: list[bytes]) -> bytes:
    """A real mismatch: a feature this host lacks (one the compile disabled) turned on."""
    first = next(i for i, x in enumerate(features) if x.startswith(b"-"))
    return b",".join([*features[:first], b"+" + features[first][1:], *features[first + 1 :]])


def test_configure_quiets_only_the_tuning_attribute_false_alarm(tmp_path):
    stdout, _ = _probe(tmp_path, "configure")  # compile and write the cache entry
    value, hits, misses = stdout.split()
    assert hits == "0" and misses != "0"
    loaded = [value, misses, "0"]  # every kernel a cache hit, nothing compiled
    _edit_features(tmp_path, _as_on_avx512)

    stdout, stderr = _probe(tmp_path, "plain")  # JAX as it is: the false alarm, twice
    assert "Target machine feature +prefer-no-gather is not  supported" in stderr
    assert "Target machine feature +prefer-no-scatter is not  supported" in stderr
    assert stdout.split() == loaded  # yet loaded from the cache, with the same result

    stdout, stderr = _probe(tmp_path, "configure")
    assert stdout.split() == loaded
    assert "cpu_aot_loader" not in stderr, stderr

    _edit_features(tmp_path, _with_missing_isa)  # a real instruction-set mismatch
    stdout, stderr = _probe(tmp_path, "configure")
    assert re.search(r"cpu_aot_loader\.cc:\d+\] .* feature \+[\w.-]+ is not  supported", stderr)
    assert "+prefer-no-gather is not" not in stderr
