"""The live browser viewer (issue 17): uniform and adaptive meshes relit in WebGL2 as the user turns the
environment.

* :mod:`harness.viewer.export` builds the meshes and writes the documented export (glTF 2.0 meshes,
  float16 transfer restricted to the union of the top-k columns over a ring of rotations, float32
  lighting per ring rotation, mesh error against per-pixel PRT), format in ``docs/viewer-format.md``;
* ``templates/index.html`` is the page (WebGL2, relighting by transform feedback);
* :mod:`harness.viewer.browser` drives headless Chromium over the DevTools protocol, and
  :mod:`harness.viewer.check` measures the page (console errors, blank canvas, the moving shadow,
  relight rate, agreement with ``prt-harness render``).
"""
