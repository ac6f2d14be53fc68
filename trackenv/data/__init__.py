"""Data: V2V4Real / AB3DMOT file readers and writers, and the synthetic scenario generator."""
