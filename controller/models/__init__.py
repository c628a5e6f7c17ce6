"""The CLME estimator's trained models (``clme_*.json``) and their training (`clme_train`)."""
