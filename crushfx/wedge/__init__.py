"""Wedges: parameter sweeps of a scene, one headless run per variant, on this machine or on a Ray cluster.

``python -m crushfx.wedge SCENE.toml --param KEY=SPEC ... --out DIR``. Modules: :mod:`spec` (parsing ``--param``
specs and expanding them into variants), :mod:`variant` (ids, resolved scenes, folders), :mod:`worker` (one variant
in its own process: video, metrics.json), :mod:`engines` (the local process pool and Ray), :mod:`report`
(wedge.csv, the contact sheet, plots), :mod:`tomlw` (writing a config back as TOML).
"""
