"""Pictures for people: :mod:`.draw` draws the pipeline (projected and fused depth, boxes with
their depth, colour bars), :mod:`.figures` composes figures from them (labels, overlays, stacks).
Images in and out, nothing written to files.
"""
