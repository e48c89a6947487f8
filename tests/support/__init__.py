"""Test support: what the tests need that is no part of the product (importable as ``tests.support``)."""
