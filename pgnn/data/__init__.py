"""Contact data: the MuJoCo scene, controller, trajectories and cached datasets."""

from pgnn.data.dataset import Dataset, dataset_dir, load_dataset

__all__ = ["Dataset", "dataset_dir", "load_dataset"]
