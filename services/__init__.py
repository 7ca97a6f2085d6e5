"""The service processes (ingest, detector, fusion), installed as ``wastedepth.services``.

Each is one small module with a ``main(argv)``: it wires library calls to Zenoh key
expressions and holds no algorithm of its own.
"""
