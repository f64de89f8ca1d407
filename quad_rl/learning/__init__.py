"""Learning, ROS-free: the training config (train_config), the SB3 loop (training), evaluation
on held-out starts (evaluation), ONNX export (export), the shipped policies (pretrained) and
the robustness table (robustness)."""
