"""Evaluation: ScanNet-style AP, semantic scores, dataset GT readers, proposal quality, the synthetic benchmark."""
