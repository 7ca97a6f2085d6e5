"""Wire recordings: what ``wastedepth record`` writes and a replay reads back.

:mod:`.core` says what a recording is and how a replay rewrites its messages (no I/O),
:mod:`.mcap_file` writes and reads it as an MCAP file (the ``record`` extra), and
:mod:`.foxglove_views` turns wire messages into Foxglove's JSON messages for ``--view`` channels
and the live view. A recorded simulator folder is something else:
:mod:`wastedepth.io.recorded_folder`.
"""
