name: conv_se
