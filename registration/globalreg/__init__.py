"""Global alignment: hypotheses for a pose with no usable initial guess."""
