"""The Rerun recording every process of a run shares, one module per concern.

:mod:`~runtime.recording.names` (application id, file name, timelines),
:mod:`~runtime.recording.stream` (a process's buffered stream, sent off the control thread),
:mod:`~runtime.recording.process` (a node's recorders in a recorder process of their own),
:mod:`~runtime.recording.sinks` (:func:`~runtime.recording.sinks.init`: a file, a viewer or
nothing), :mod:`~runtime.recording.flags` (``--rerun``, ``--recording-id``),
:mod:`~runtime.recording.parts` (one part per process of a launched run, merged at its end),
:mod:`~runtime.recording.contents` (reading a file back), :mod:`~runtime.recording.view`
(``sspql view``) and :mod:`~runtime.recording.viewer` (the viewer as a child process),
:mod:`~runtime.recording.blueprint` (the default layout) and
:mod:`~runtime.recording.draw` (drawing helpers of the recorders in ``controller.recorder``
and ``sim.recorder``).
"""
