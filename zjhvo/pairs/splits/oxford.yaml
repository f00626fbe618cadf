# Oxford Radar RobotCar as BEV-ODOM2 splits it: three training and four test runs; the tables
# name the test runs by day and hour of January 2019 (11-12, 15-13, 16-14, 17-12), matched here
# as patterns; 2019-01-11-12-26-55 is the run the reference code names.
# ASSUMPTION: the training runs are not named in the paper; BEV-ODOM2's README shows
# 2019-01-11-13-24-51 and 2019-01-14-14-15-12 in its data folder, and the third could not be
# found. Add it here (or pass your own file) when you know it.
name: oxford-3-4
assumption: "test runs matched by day and hour; training runs from BEV-ODOM2's README, the third is not known"
train: [oxford_2019-01-11-13-24-51, oxford_2019-01-14-14-15-12]
test: [oxford_2019-01-11-12-*, oxford_2019-01-15-13-*, oxford_2019-01-16-14-*, oxford_2019-01-17-12-*]
