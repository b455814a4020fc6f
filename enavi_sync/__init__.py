"""eNavi synchronization: from raw sensor streams to synchronized training tuples.

- :mod:`enavi_sync.codec`: the EVT 3.0 decoder and encoder, the EventPacket reader;
- :mod:`enavi_sync.core`: trigger/frame/odometry alignment, event windows and histograms, the
  RGB->event homography, the parameters (pure: no rclpy);
- :mod:`enavi_sync.formats`: the HDF5 episode file and the dataset folder with its manifest;
- :mod:`enavi_sync.commands`: ``enavi-convert``, ``enavi-dataset``, ``enavi-calibrate``;
- :mod:`enavi_sync.node`: ``enavi-sync-node``, the same synchronization online (the only rclpy user).
"""
