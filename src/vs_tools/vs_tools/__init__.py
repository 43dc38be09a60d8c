"""The vs command line, launcher, recorder, bags, reports and demos."""
