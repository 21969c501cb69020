"""The primitives of the vocabulary, one module per family (see ``services.executor.vocabulary``)."""
