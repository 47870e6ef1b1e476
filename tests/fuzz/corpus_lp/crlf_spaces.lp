3

C:\capture\img_001.jpg 0 0 2
my photo  two.jpg	1e0  0 0
  three.JPG -3 4 0.0E+00   
