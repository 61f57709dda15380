"""The world process: ground truth, the onboard-detector stand-in, scoring, the clock master."""
