"""Camera grabber: any OpenCV capture source to CameraFrame messages."""
