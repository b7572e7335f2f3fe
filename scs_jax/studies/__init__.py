"""The thesis's studies, one module per figure family (``scs-jax reproduce STUDY``).

- ``single_node``, ``fig11``: §3.3.2, Figs. 11–13, SCS against FT at one node; its report.
- ``fig20``, ``system_pfa``: §4.4.1, Fig. 20, system P(FA) against node P(FA); the
  analytic prediction.
- ``sigma_cmd``: SPEC §10.3, Figs. 20 and 22 against the command σ the model assumes.
- ``fig21``: §4.4.2, Fig. 21, a thruster stuck off, suspects against temperature SNR.
- ``noise_free``: §4.4, every single fault at tiny noise, its suspect set.
- ``accel``: §4.4.3–4.4.4, the accelerometer-fault setting of Figs. 22–28.
- ``roc``: §4.4.3, Figs. 22–25, one ROC study, parametrized by Fig. 22 (the IMUs) and
  Fig. 24 (F/σ_env).
- ``fig27``: §4.4.4, Figs. 26–28, redundant accelerometers, SCS against tuned FT.
- ``report``: the one report writer (JSON, CSV, PNG, Markdown).

Each study function takes ``(out_dir=None, *, trials=None, seed=0, quick=False, ...)``
and returns ``(report, text)``: the JSON report (also written to ``out_dir`` with a CSV
and, when matplotlib is installed, a PNG) and the printed text, ours beside the
thesis's. The spacecraft itself (parameters, simulator, faults, model, scenarios) is
``scs_jax.apps.spacecraft``; this package holds no library code.
"""
