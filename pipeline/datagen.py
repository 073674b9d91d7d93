"""The data stages live in pipeline.data (stages, dataset, executor, generate); the names that
code outside the package still imports from here."""

from pipeline.data.generate import generate
from pipeline.data.stages import DataGenError, DataParams

__all__ = ["DataGenError", "DataParams", "generate"]
