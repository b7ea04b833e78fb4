"""zod-sam-dataset: SAM-enhanced dense segmentation datasets from ZOD and Iseauto."""

__version__ = "0.4.0"
