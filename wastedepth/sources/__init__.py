"""Sensor sources for ingest: devices, sockets and files turned into in-process events.

Each module adapts one kind of input (the simulator, a recorded folder, a RealSense camera or
recording, Velodyne packets over UDP or in a pcap, a ROS bag or MCAP file) to the one interface
of :mod:`wastedepth.sources.base`. Sources only read: they publish nothing and know nothing of
Zenoh; the ingest service maps their clocks, names their frames and publishes them. Pure decoding
(packets, ROS messages) lives in library modules beside them
(``wastedepth.sources.velodyne_packets``,
``wastedepth.sources.rosmsg``). Flags and the choice of sources are in
:mod:`wastedepth.sources.options`.
"""
