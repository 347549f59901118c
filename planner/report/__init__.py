"""`hazfleet report`: the paper's figures and tables."""
