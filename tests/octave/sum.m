function s = sum(x, varargin)
  % Octave 7 stand-in for MATLAB's sum(x, vecdim, 'omitnan')
  omit = any(strcmp(varargin, 'omitnan'));
  args = varargin(~strcmp(varargin, 'omitnan'));
  if omit
    x(isnan(x)) = 0;
  end
  if ~isempty(args) && isnumeric(args{1}) && numel(args{1}) > 1
    s = x;
    for d = args{1}
      s = builtin('sum', s, d);
    end
  else
    s = builtin('sum', x, args{:});
  end
end
