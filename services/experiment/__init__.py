"""Operator studies: the plan of trials and the driver that runs them through the services."""
