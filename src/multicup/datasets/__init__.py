"""Dataset readers and scene sources: files, Suction FCN, GraspNet/SuctionNet, synthetic scenes."""
