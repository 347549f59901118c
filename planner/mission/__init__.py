"""The mission machine: its events and actions, flights, operator and resume handling, the journal and replay."""
