"""The data stages and the dataset folder: procedural scene families, stage functions, executor, dataset records."""
