"""How the project's processes run, beside the wire contract they speak: ``blas`` (the numerical
kernels pinned before numpy loads, one BLAS thread), ``lifetime`` (a node ends with its
launcher, orphan clean-up, exit statuses), ``throttle`` (the warning throttle every node uses),
``ros_node`` (the node runner: parameters, the executor, ``run_node``), ``discovery`` (no
message lost to discovery, the graph's endpoints) and ``doctor`` (``tissue-doctor``).

This ``__init__`` imports none of them; ``ros_node`` and ``discovery`` import rclpy, the
others do not (``doctor`` only inside its ``main``).
"""
