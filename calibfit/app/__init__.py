"""The application layer: the whole chain, put together.

The pipeline (the one module that knows the whole chain from recording to
coefficient file), declarative recipes and fleet batch runs.
"""
