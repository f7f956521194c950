"""The simulated rig: world physics and simulated devices speaking each SDK's language. Knows nothing of protocols or the application."""
