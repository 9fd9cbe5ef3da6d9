"""datafactory: a reproducible dataset factory for learned drone exploration."""

from datafactory.io.dataset import Dataset, open_dataset
from datafactory.version import __version__

__all__ = ["Dataset", "__version__", "open_dataset"]
