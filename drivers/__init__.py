"""Device layer: interfaces, sample types, the XELA CAN layout, and the real drivers over the vendors' SDKs.
Imports nothing of ours."""
