% Runs the reference MATLAB code of Pavlakos et al. (github.com/geopavlakos/object3d) on the cases
% of benches/bench_class_fit.py. Not part of semkp: a driver for the peer comparison only.
%   octave --no-gui -q --eval "run_reference('<object3d checkout>', 'cases.json', 'out.json')"
% Each case gives W_hp (2 x p, the keypoints in a 64-px heatmap frame, as the reference's pipeline
% sees them), score (p), W_ho (3 x p, K^-1 [u; 1]), mu (3 x p) and pc (3k x p). Both fits are
% called with their defaults, FP started from the WP rotation as the reference's demoFP.m does.
function run_reference(root, infile, outfile)
  addpath(genpath(fullfile(root, 'code')));
  addpath(genpath(fullfile(root, 'manopt')));
  warning('off', 'all');
  cases = jsondecode(fileread(infile));
  n = numel(cases);
  out = cell(n, 1);
  for i = 1:n
    c = cases(i);
    if iscell(cases); c = cases{i}; end
    dict.mu = c.mu;
    dict.pc = c.pc;
    if isempty(dict.pc); dict.pc = zeros(0, size(dict.mu, 2)); end
    score = c.score(:)';
    t0 = tic;
    wp = PoseFromKpts_WP(c.W_hp, dict, 'weight', score, 'verb', false, 'lam', 1);
    t_wp = toc(t0);
    t0 = tic;
    fp = PoseFromKpts_FP(c.W_ho, dict, 'R0', wp.R, 'weight', score, 'verb', false);
    t_fp = toc(t0);
    out{i} = struct('R_wp', wp.R, 'R_fp', fp.R, 'T_fp', fp.T, 't_wp', t_wp, 't_fp', t_fp);
  end
  fid = fopen(outfile, 'w');
  fprintf(fid, '%s', jsonencode(out));
  fclose(fid);
end
