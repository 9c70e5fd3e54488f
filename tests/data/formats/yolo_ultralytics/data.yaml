# Ultralytics YOLO dataset: drone sample
path: ../datasets/drone  # dataset root dir
train: images  # train images (relative to 'path')
val: images

# Classes
names: ['drone', 'bird']
