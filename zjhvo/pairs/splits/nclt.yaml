# NCLT as BEV-ODOM2 splits it: three training and four test sessions; the tables name the test
# sessions 2012-02-02, 2012-02-19, 2012-03-17 and 2012-08-20.
# ASSUMPTION: the training sessions are not named in the paper; BEV-ODOM2's README shows
# 2012-01-08 and 2013-04-05 in its data folder, and the third could not be found. Add it here
# (or pass your own file) when you know it.
name: nclt-3-4
assumption: "training sessions 2012-01-08 and 2013-04-05 taken from BEV-ODOM2's README; the third is not known"
train: [nclt_2012-01-08, nclt_2013-04-05]
test: [nclt_2012-02-02, nclt_2012-02-19, nclt_2012-03-17, nclt_2012-08-20]
