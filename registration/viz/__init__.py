"""Look at a registration: a Rerun inspector of every iteration (``rerun_inspector``) and PNG plots (``plots``).

The hooks an inspector implements (``Inspector``, ``IterationState``, ``NullInspector``) belong to
the loop that calls them: ``registration.icp.hooks``.
"""
