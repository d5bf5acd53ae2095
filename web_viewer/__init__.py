"""gastwin web_viewer: the live plant and its digital twin in the browser (viser), and replay of
trace files. ``python -m web_viewer`` (see :mod:`web_viewer.cli`) serves it.

Pure logic, no viser (docs/ARCHITECTURE.md habit 13):

- :mod:`web_viewer.frames`: what to draw at time t (robots placed along their paths, task
  markers coloured by priority and state, twin ghosts beyond a threshold) from a live plant;
- :mod:`web_viewer.timeline`: the same frames from a trace file, at any t;
- :mod:`web_viewer.layout`: the station's static geometry (cells merged into few boxes);
- :mod:`web_viewer.live`: the runner that advances plant and twin in scaled real time in a
  background thread, with a command queue (raise alarm, switch allocator, pause, speed).

The viser shell: :mod:`web_viewer.scene` (the 3D scene, updated in place inside
``server.atomic()``), :mod:`web_viewer.panel` (the GUI) and :mod:`web_viewer.app` (the live
and replay viewers). Dependencies run one way: web_viewer -> desim -> planning.
"""
