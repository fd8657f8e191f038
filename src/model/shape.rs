//! [`ConvShape`]: the one spelling of a convolution's shape, shared by the model, the CPU reference,
//! the tuner and every GPU variant (a leaf: it imports nothing from the crate).

/// Output size of a convolution along one axis: `⌈in / stride⌉` for k = 1 (pad 0) and k = 3 (pad 1).
#[inline]
pub fn conv_out_size(input: usize, kernel: usize, stride: usize) -> usize {
    let pad = (kernel - 1) / 2;
    (input + 2 * pad - kernel) / stride + 1
}

/// One 2-D convolution's shape: square `kernel`×`kernel` window, padding `(kernel − 1) / 2` ("same"
/// for odd kernels), the same `stride` in both axes, dilation 1, groups 1, over an `in_h`×`in_w`
/// input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ConvShape {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size (1 or 3 in FIDNet).
    pub kernel: usize,
    /// Stride (1 or 2 in FIDNet).
    pub stride: usize,
    /// Input rows.
    pub in_h: usize,
    /// Input columns.
    pub in_w: usize,
}

impl ConvShape {
    /// Zero padding on every side.
    pub fn pad(&self) -> usize {
        (self.kernel - 1) / 2
    }

    /// Output rows.
    pub fn out_h(&self) -> usize {
        conv_out_size(self.in_h, self.kernel, self.stride)
    }

    /// Output columns.
    pub fn out_w(&self) -> usize {
        conv_out_size(self.in_w, self.kernel, self.stride)
    }

    /// Taps of the window (`kernel²`).
    pub fn taps(&self) -> usize {
        self.kernel * self.kernel
    }

    /// Values of an OIHW weight (`cout · cin · kernel²`).
    pub fn weight_len(&self) -> usize {
        self.cout * self.cin * self.taps()
    }

    /// Values of a planar `[cin][in_h][in_w]` input.
    pub fn input_len(&self) -> usize {
        self.cin * self.in_h * self.in_w
    }

    /// Values of a planar `[cout][out_h][out_w]` output.
    pub fn output_len(&self) -> usize {
        self.cout * self.out_h() * self.out_w()
    }

    /// 2·M·N·K: floating-point operations of the convolution.
    pub fn flops(&self) -> u64 {
        2 * (self.out_h() * self.out_w()) as u64
            * self.cout as u64
            * (self.cin * self.taps()) as u64
    }

    /// Whether it is a 3×3 stride-1 convolution (the shapes the Winograd variants compute).
    pub fn is_3x3_s1(&self) -> bool {
        self.kernel == 3 && self.stride == 1
    }

    /// The same convolution over another input size.
    pub fn with_input(self, in_h: usize, in_w: usize) -> ConvShape {
        ConvShape { in_h, in_w, ..self }
    }

    /// The same convolution over another number of input channels (a slice of a concatenated input).
    pub fn with_cin(self, cin: usize) -> ConvShape {
        ConvShape { cin, ..self }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_sizes_follow_padding_and_stride() {
        let s = ConvShape {
            cin: 5,
            cout: 7,
            kernel: 3,
            stride: 2,
            in_h: 9,
            in_w: 10,
        };
        assert_eq!((s.pad(), s.out_h(), s.out_w()), (1, 5, 5));
        assert_eq!(s.weight_len(), 7 * 5 * 9);
        assert_eq!(s.flops(), 2 * 25 * 7 * 45);
        let one = ConvShape {
            kernel: 1,
            stride: 1,
            ..s
        };
        assert_eq!((one.pad(), one.out_h(), one.out_w()), (0, 9, 10));
    }
}
