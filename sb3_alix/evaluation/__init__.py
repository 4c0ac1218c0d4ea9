"""Evaluation: reference scores, aggregate metrics and reports."""
