"""Training GoToNet on finished runs (``datafactory train``); needs the ``train`` extra.

Importing this package imports nothing heavy: :mod:`datafactory.train.config` is read by
every manifest, and PyTorch is imported only by the modules that use it.
"""
