"""The sheet world: grid geometry, physics, exposure, scenarios, the wire contract and the simulator node.

Everything here except ``sim_node`` and ``interfaces`` is plain numpy with no ``rclpy`` import.
"""
