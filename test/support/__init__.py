"""Helpers the tests import: node processes, fault inputs, recorded faults."""
