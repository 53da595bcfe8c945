"""Do the engines agree: with the model (check, conformance), with a fine reference (accuracy),
and how fast each runs (speed)?"""
