"""ROS 2 interop without a ROS installation: rmw_zenoh's wire format and the CDR mapping.

``wire`` names rmw_zenoh's keys, liveliness tokens, QoS chunks, GIDs and attachments; ``convert``
turns our messages into the standard ROS 2 messages (and Twist / String back) through rosbags.
Neither imports Zenoh; ``lrognav.transport.rmw_zenoh`` and ``services/ros2_bridge`` put them on
the bus. Needs the ``ros2`` extra (``rosbags``, ``xxhash``).
"""
