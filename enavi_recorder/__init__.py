"""eNavi recorder: the trigger-aware rosbag2 recorder node, episode bookkeeping and stream health."""
