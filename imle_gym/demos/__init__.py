"""Demonstrations on disk in robomimic's HDF5 layout, and their training view.

>>> from imle_gym import demos
>>> ds = demos.load("datasets/pusht/pusht_expert_200.hdf5")
>>> train, valid = ds.split(0.1); windows = demos.SequenceDataset(train, ["state"])
"""

from imle_gym.demos.dataset import DemoDataset, load, make_from_demo_file
from imle_gym.demos.episode import Episode
from imle_gym.demos.sequence import SequenceDataset
from imle_gym.demos.store import DemoFileError, DemoWriter, save

__all__ = ["DemoDataset", "DemoFileError", "DemoWriter", "Episode", "SequenceDataset",
           "load", "make_from_demo_file", "save"]
