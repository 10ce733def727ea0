# @package _global_
# The configured sizes as they are (the default).
