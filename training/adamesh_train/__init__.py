"""AdaMesh Live toolkit: corpus generation, training, export and evaluation of the runtime's models."""

__version__ = "0.1.0"
