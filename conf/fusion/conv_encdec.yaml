name: conv_encdec
