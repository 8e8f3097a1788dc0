"""M0 -> M1 model reduction (component-mode synthesis)."""
