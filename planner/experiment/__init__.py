"""The paper's experiment: the headless engine, the parallel runner and its command."""
