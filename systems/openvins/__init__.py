"""OpenVINS (rpng/open_vins, GPL-3.0) through a C++ runner linked against its library."""
