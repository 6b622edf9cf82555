"""
The analysis layer, in the shape of tracetools_analysis: load, compute, present.

- :mod:`.loading`: one typed :class:`~.loading.Run` from a bag or from a core ``SimResult``;
- :mod:`.metrics`: the metrics of a Run (the formulas stay in ``srrc_ros.core.metrics``);
- :mod:`.plots`: the one matplotlib (Agg) setup and the figure style;
- :mod:`.report`: Markdown tables, every cell formatted from data;
- :mod:`.comparison`: the five controllers on the paper's "same or superior" claim (srrc-demo).

The command lines (``srrc-analyze``, ``srrc-demo``, ``srrc-bench``, ``srrc-design``,
``srrc-study``) are thin scripts over it (docs/architecture.md §2). No rclpy here: a bag is
read with ``srrc_ros.bag.reader``.
"""
