"""The ROS 2 nodes: thin rclpy glue over the library's stages.

Only :mod:`.common` and the ``*_node`` modules import rclpy; :mod:`.logic`,
:mod:`.params`, :mod:`.health` and :mod:`.qos` are plain Python and are what
the tests exercise without a ROS runtime.
"""
